"""The closed-loop tables of ``causalvad reproduce``: closed loop on the default world, and the
paper's zero-shot table on a shifted world.

Per (planner, seed), one cached file ``OUT/drive/{planner}-s{seed}.json`` (written atomically;
an existing file with the same spec, routes, world, shift and the same driving and PDMS rules
(``sim.profile``) is reused, so an interrupted run resumes), holding:

* ``closed_loop``: ``sim.drive.run_drive`` on the default world's ``val`` routes 0..routes-1
  (non-reactive, 2 Hz re-planning, PDMS every 2 s): DS / RC / SR, infractions, abilities, PDMS
  with every sub-score, per route;
* ``inertia``: ``sim.inertia.run_inertia`` on ``inertia_routes`` routes;
* ``zero_shot``: PDMS alone (NAVSIM's protocol, as the paper's zero-shot table; no closed loop)
  on the *shifted* world's ``val`` routes, for each ego-velocity perturbation of
  ``PERTURBATIONS`` applied to what the planner reads.

The shifted world (``SHIFT``) is the default world with every confounder knob at 0 (train's
shortcuts absent: ego starts off its equilibrium speed, a third of the scenes straight, braking
mid-block as often as at junctions, pedestrians and cones decoupled from crosswalks and
barriers, cut-ins ten times as often) and a noisier sensor (raster height / intensity noise
0.03 -> 0.06, dropout 0.02 -> 0.05). Road widths, cruise speeds (8..13.5 m/s) and the traffic
density mix are fixed by the world's code, not by its config, so they are not shifted; weather
already spans its whole range [0, 1] by default.

Cells: mean and std (ddof 1; 0 for one seed) over seeds. A spec whose result does not depend on
the seed (``constant-velocity``, ``expert``, ``always-brake``) is driven once.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from causalvad.data.fingerprint import world_record
from causalvad.eval.verdicts import CLOSED_LOOP_CLAIMS, claim_verdicts, shown
from causalvad.filenames import seed_stem
from causalvad.jsonfile import write_json
from causalvad.sim.compare import as_comparison, compare_loaded, difference_text
from causalvad.sim.profile import driving_rules, pdms_rules, profile_record

SHIFT = {"ego_inertia": 0.0, "straight_bias": 0.0, "intersection_decel": 0.0, "co_occurrence": 0.0, "map_inertia": 0.0,
         "raster_noise": 0.06, "raster_dropout": 0.05}
PERTURBATIONS = {"none": None, "×0": {"factor": 0.0}, "×0.5": {"factor": 0.5}, "×1.5": {"factor": 1.5},
                 "100 m/s": {"fixed_mps": 100.0}}
SEEDLESS = ("constant-velocity", "expert", "always-brake")
PDMS_KEYS = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
DRIVING_KEYS = ("driving_score", "route_completion", "success_rate")
VERSION = 2  # 2: the inertia test counts false starts (sim/inertia.py)


def shifted_world(world, shift: dict | None = None):
    """The WorldConfig ``world`` with ``shift`` (default ``SHIFT``) applied, validated."""
    shift = SHIFT if shift is None else shift
    fields = {f.name for f in dataclasses.fields(world)}
    bad = sorted(set(shift) - fields)
    if bad:
        raise ValueError(f"shift {bad}: not world config fields (valid: {', '.join(sorted(fields))})")
    return dataclasses.replace(world, **shift).validate()


def drive_planner(world_dir: Path, spec: str, seed: int, routes: int, inertia_routes: int, shift: dict | None = None,
                  batch: int = 8, progress: bool = False, cache_dir=None, label: str | None = None) -> dict:
    """Everything one cached file holds (see the module doc) for ``spec`` at ``seed``;
    ``cache_dir``: where ego-mlp caches its weights if the world store is read-only; ``label``:
    the progress bar's name of the planner (e.g. 'VAD-s0')."""
    from causalvad.sim.drive import round_floats, run_drive  # heavy: scipy, shapely
    from causalvad.sim.inertia import run_inertia  # heavy: scipy, shapely
    from causalvad.sim.pdms import aggregate_pdms  # heavy: scipy, shapely
    from causalvad.eval.evaluate import fit_ego_mlp  # heavy: torch
    from causalvad.sim.planners import make_planner  # heavy: scipy, shapely, torch
    from causalvad.sim.routes import draw_route  # heavy: scipy, shapely
    from causalvad.sim.vector import pdms_many  # heavy: scipy, shapely, torch
    from causalvad.world.pairs_store import read_world_config  # heavy: scipy, shapely

    world = read_world_config(world_dir)
    if spec == "ego-mlp":
        fit_ego_mlp(world_dir, seed, cache_dir=cache_dir)  # kept when the metrics stage fitted it already
    planner, record = make_planner(spec, world_dir, None, seed=seed, cache_dir=cache_dir)
    closed = run_drive(world, "val", planner, routes=routes, batch=batch, progress=progress, label=label or Path(spec).name)
    closed["planner"], closed["planner_record"] = spec, record
    closed.update(world_record(world_dir))  # the block is a DRIVE.json: drive-compare checks its world
    inertia = run_inertia(world, planner, routes=inertia_routes, batch=batch)
    shifted = shifted_world(world, shift)
    perturbs = {"none": None} if spec in ("expert", "always-brake") else PERTURBATIONS
    makers = [lambda i=i: draw_route(shifted, "val", i) for i in range(routes)]
    frames = pdms_many(shifted, "val", planner, makers, perturbs, batch=batch)
    zero_shot = {label: aggregate_pdms(f) for label, f in frames.items()}
    return round_floats({"version": VERSION, "spec": spec, "seed": seed, "routes": routes, "inertia_routes": inertia_routes,
                         "world": str(world_dir), "shift": SHIFT if shift is None else shift, "planner_record": record,
                         "closed_loop": closed, "inertia": inertia, "zero_shot": zero_shot})


def current_profile() -> dict:
    """The driving and PDMS rules a drive is scored under now (``sim.profile``'s defaults), as
    DRIVE.json records them (``profile_record``, floats rounded as the cache stores them)."""
    from causalvad.sim.drive import round_floats  # heavy: scipy, shapely

    return json.loads(json.dumps(round_floats(profile_record(driving_rules(), pdms_rules()))))


def _matches(cached: dict, spec: str, routes: int, inertia_routes: int, world: Path, shift: dict | None,
             profile: dict | None = None) -> bool:
    """Whether a cached file was made with these settings and under the same driving and PDMS
    rules (``profile``, default ``current_profile()``: every field of both, so a rule that changed
    since, or a file from before profiles, is recomputed)."""
    want = {"version": VERSION, "spec": spec, "routes": routes, "inertia_routes": inertia_routes, "world": str(world),
            "shift": SHIFT if shift is None else shift}
    if not all(cached.get(k) == v for k, v in want.items()):
        return False
    closed = cached.get("closed_loop")
    recorded = closed.get("profile") if isinstance(closed, dict) else None
    return recorded == (current_profile() if profile is None else profile)


def drive_path(out: Path, name: str, seed: int) -> Path:
    """Where one planner's cached result lives: ``OUT/drive/{slug(name)}-s{seed}.json``."""
    return Path(out) / "drive" / f"{seed_stem(name, seed)}.json"


def cached_drive(out: Path, name: str, seed: int, spec: str, world: Path, routes: int, inertia_routes: int,
                 shift: dict | None, batch: int, progress: bool) -> dict:
    """``drive_path``, computed unless a matching one exists."""
    path = drive_path(out, name, seed)
    if path.is_file():
        try:
            cached = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON ({e}); delete it to recompute") from None
        if _matches(cached, spec, routes, inertia_routes, world, shift):
            return cached
        if progress:
            print(f"[closed loop] {path}: made for other settings; recomputing", flush=True)
    if progress:
        print(f"[closed loop] driving {name} (seed {seed}, {spec}) on {routes} routes", flush=True)
    result = drive_planner(world, spec, seed, routes, inertia_routes, shift, batch=batch, progress=progress, cache_dir=out,
                           label=f"{name}-s{seed}")
    write_json(path, result, indent=1, sort_keys=True)  # strict JSON: a NaN is written as null with its reason
    return result


def _cell(values: list) -> dict:
    arr = np.array([v for v in values if v is not None], dtype=np.float64)
    if arr.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0, "n": int(arr.size)}


def closed_loop_row(results: list[dict]) -> dict:
    """Cells of the closed-loop table from one planner's cached results (one per seed)."""
    from causalvad.sim.routes import ABILITIES  # heavy: scipy, shapely

    row = {k: _cell([r["closed_loop"]["pdms"].get(k) for r in results]) for k in PDMS_KEYS}
    row.update({k: _cell([r["closed_loop"]["driving"][k] for r in results]) for k in DRIVING_KEYS})
    for a in ABILITIES:
        row[f"ability_{a}"] = _cell([r["closed_loop"]["driving"]["abilities"][a]["success_rate"] for r in results])
    row["inertia_start_rate"] = _cell([r["inertia"]["start_rate"] for r in results])
    row["inertia_false_start_rate"] = _cell([r["inertia"]["false_start_rate"] for r in results])
    row["inertia_time_to_start_s"] = _cell([r["inertia"]["mean_time_to_start_s"] for r in results])
    return row


def closed_loop_tables(out: Path, world: Path, planners: dict[str, list[tuple[int, str]]], routes: int, seeds: int,
                       progress: bool, inertia_routes: int | None = None, shift: dict | None = None, batch: int = 8,
                       reference: str | None = "VAD", claims_of: str = "CausalVAD") -> dict:
    """{'closed_loop': {name: row}, 'zero_shot': {name: {perturbation: {metric: cell}}}, 'meta'}, and
    where ``reference`` is among the planners 'paired' (``sim.compare.compare_loaded``: every
    planner against it over the same routes, with intervals) and 'verdicts' (the paper's
    closed-loop claims for ``claims_of``, ``eval.verdicts.CLOSED_LOOP_CLAIMS``). ``reference`` None:
    neither (a pass that only fills the cache skips their bootstrap).

    ``planners``: table name -> [(seed, spec)] with spec a run folder, 'constant-velocity',
    'ego-mlp' or 'expert'; the first ``seeds`` entries of each are used (one for a seedless spec).
    A cell is {'mean', 'std', 'n'} (``n``: seeds with a value; an ability no route tests has none).
    """
    if routes < 1 or seeds < 1:
        raise ValueError(f"closed-loop tables: routes={routes}, seeds={seeds}; expected both >= 1")
    inertia_routes = max(2, routes // 5) if inertia_routes is None else int(inertia_routes)
    world = Path(world).resolve()
    closed, zero, files = {}, {}, {}
    for name, entries in planners.items():
        if not entries:
            raise ValueError(f"closed-loop tables: planner {name!r} has no (seed, spec) entry")
        entries = [(int(s), str(spec)) for s, spec in entries][:seeds]
        if entries[0][1] in SEEDLESS:
            entries = entries[:1]
        results = [cached_drive(out, name, s, spec, world, routes, inertia_routes, shift, batch, progress) for s, spec in entries]
        files[name] = [(drive_path(out, name, s), r["closed_loop"]) for (s, _), r in zip(entries, results)]
        closed[name] = closed_loop_row(results)
        zero[name] = {label: {k: _cell([r["zero_shot"].get(label, {}).get(k) for r in results]) for k in PDMS_KEYS}
                      for label in PERTURBATIONS if any(label in r["zero_shot"] for r in results)}
    tables = {"closed_loop": closed, "zero_shot": zero}
    if reference in files:
        tables["paired"] = compare_loaded(files, reference=reference)
        if claims_of in files:
            tables["verdicts"] = claim_verdicts(as_comparison(tables["paired"]), planner=claims_of, claims=CLOSED_LOOP_CLAIMS)
    return {**tables,
            "meta": {"routes": routes, "inertia_routes": inertia_routes, "seeds": seeds, "split": "val",
                     "shift": SHIFT if shift is None else shift, "perturbations": list(PERTURBATIONS)}}


def _f(cell: dict, digits: int, scale: float = 1.0) -> str:
    if not cell or cell.get("mean") is None:
        return "–"
    text = f"{cell['mean'] * scale:.{digits}f}"
    if cell.get("n", 0) > 1:
        text += f" ± {cell['std'] * scale:.{digits}f}"
    return text


def closed_loop_lines(tables: dict) -> list[str]:
    """Markdown for the report: the closed-loop table, the abilities and inertia test, the zero-shot table."""
    from causalvad.sim.routes import ABILITIES  # heavy: scipy, shapely

    meta = tables["meta"]
    shift = ", ".join(f"{k}={v}" for k, v in meta["shift"].items())
    lines = ["## Closed loop (split: val, non-reactive agents, 2 Hz re-planning)", "",
             f"{meta['routes']} routes of 20–40 s per planner and seed (`causalvad drive`); PDMS = NC × DAC × (5·TTC + 5·EP + 2·C) / 12 "
             "on key frames every 2 s (4 s open-loop rollouts, the expert as reference); DS = 100 × RC × Π penalties; "
             "RC: route completed (%); SR: routes completed without infraction (%). Cells: mean ± std over seeds.", "",
             "| | PDMS | NC | DAC | TTC | EP | C | DS | RC (%) | SR (%) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in tables["closed_loop"].items():
        cells = [_f(row[k], 3) for k in PDMS_KEYS] + [_f(row["driving_score"], 1), _f(row["route_completion"], 1, 100.0),
                                                       _f(row["success_rate"], 1, 100.0)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Ability success rates (%) and the inertia test ({meta['inertia_routes']} routes: the ego stands behind "
              "a standing lead that drives off; share started within 3 s of it, share that drove off before it (a false "
              "start, not counted as a start), mean time to start):", "",
              "| | " + " | ".join(a.replace("_", " ") for a in ABILITIES) + " | inertia start (%) | false start (%) | time to start (s) |",
              "|---|" + "---|" * (len(ABILITIES) + 3)]
    for name, row in tables["closed_loop"].items():
        cells = [_f(row[f"ability_{a}"], 1, 100.0) for a in ABILITIES]
        cells += [_f(row["inertia_start_rate"], 1, 100.0), _f(row["inertia_false_start_rate"], 1, 100.0),
                  _f(row["inertia_time_to_start_s"], 2)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if "paired" in tables:
        lines += ["", *paired_lines(tables["paired"], tables.get("verdicts", []))]
    labels = meta["perturbations"]
    lines += ["", "## Zero-shot: PDMS on a shifted world under ego-velocity perturbation", "",
              f"Planners trained on the default world; routes drawn from the shifted world ({shift}); the perturbation acts "
              "on the ego velocity the planner reads (ego status, CAN bus). Cells: PDMS (EP in brackets).", "",
              "| | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for name, by in tables["zero_shot"].items():
        cells = [f"{_f(by[lab]['pdms'], 3)} ({_f(by[lab]['ep'], 2)})" if lab in by else "n/a" for lab in labels]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


PAIRED_COLUMNS = (("driving_score", "Δ DS", 1.0, 1), ("route_completion", "Δ RC (%)", 100.0, 1), ("success_rate", "Δ SR (%)", 100.0, 1),
                  ("collisions_per_route", "Δ at-fault collisions per route", 1.0, 2), ("pdms", "Δ PDMS", 1.0, 3))


def paired_lines(paired: dict, verdicts: list[dict]) -> list[str]:
    """Markdown: every planner's difference to the reference over the same routes, then the verdicts."""
    ref = paired["reference"]
    one_seed = [name for name, planner in paired["planners"].items() if planner["seeds"] == 1]
    caveat = f" {', '.join(one_seed)}: one seed, so their intervals hold the routes' noise only." if one_seed else ""
    lines = [f"Paired differences to {ref} over the same {paired['routes']} routes (`causalvad drive-compare`): 95 % "
             f"bootstrap intervals, routes drawn once for all planners, seeds per planner.{caveat}", "",
             "| | " + " | ".join(c[1] for c in PAIRED_COLUMNS) + " |", "|---|" + "---|" * len(PAIRED_COLUMNS)]
    for name, planner in paired["planners"].items():
        if name != ref:
            cells = [difference_text(planner["metrics"][key]["difference"], scale, digits, mark=False)
                     if key in planner["metrics"] else "–" for key, _, scale, digits in PAIRED_COLUMNS]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if verdicts:
        lines += ["", f"The paper's closed-loop claims, {verdicts[0]['planner']} against {ref}:", ""]
        lines += [f"- {v['claim']}: {shown(v['verdict'])}" for v in verdicts]
    return lines
