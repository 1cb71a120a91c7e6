r"""Closed-loop runs of several planners on the same routes, compared with intervals: `causalvad drive-compare`.

    causalvad drive-compare --reference VAD \
        --planner VAD=d/vad-s0.json,d/vad-s1.json --planner CausalVAD=d/causalvad-s0.json,d/causalvad-s1.json \
        --out DRIVE_COMPARISON.json

A planner is one DRIVE.json per seed (`causalvad drive`), or the closed-loop table's cached
``OUT/drive/NAME-sSEED.json`` (its ``closed_loop`` block is a DRIVE.json). Every file must hold the
same routes in the same order (names), the same split, world seed, agents' mode, re-planning and
PDMS rates, scored under the same metric profile (``sim.profile``; a file without one is
``legacy``): only then are the routes paired. An ego-velocity perturbation acts on what a planner
reads, so it may differ (VAD=clean.json against "VAD ×0"=zero.json is a paired comparison); each
planner's is reported.

Per metric: each planner's value (the mean over its seeds of the value over routes), its 95 %
bootstrap interval, and the paired difference to the reference with its interval. The bootstrap is
``eval.bootstrap``'s: the routes are drawn once per replicate for every planner (they drove the
same routes, so a route's difficulty cancels in the difference), and each planner draws its own
seeds. With one seed per planner the interval holds no training noise: it says how much the
routes could move the number, not the training.

Metrics, as the closed-loop tables report them:
* ``driving_score`` (0..100), ``route_completion``, ``success_rate``: means over routes
  (stored as fractions; RC and SR printed in %, DS as it is, as every closed-loop table prints them);
* ``collisions_per_route``: pedestrian, vehicle and static-object collisions per route;
* ``pdms`` and its sub-scores: the mean over every scored key frame (NAVSIM averages frames), so
  each route weighs by its frame count.

A difference is starred only where its interval excludes 0 **and** the comparison holds at least
``MIN_STAR_ROUTES`` routes with a non-degenerate interval: over a handful of routes the
bootstrap has few distinct resamples and an interval that excludes 0 says little.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.eval.bootstrap import DEFAULT_REPLICATES, Estimand, difference_interval, interval, ratio
from causalvad.data.fingerprint import check_same_records, record_of
from causalvad.jsonfile import read_json
from causalvad.sim.profile import profile_names

ROUTE_KEYS = ("split", "world_seed", "reactive", "replan_hz", "pdms_every_s")
ROUTE_METRICS = ("driving_score", "route_completion", "success_rate", "collisions_per_route")
PDMS_METRICS = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
COLLISIONS = ("collision_pedestrian", "collision_vehicle", "collision_static")
MIN_STAR_ROUTES = 10  # below it no difference is starred: 2 routes have 3 distinct resamples
# printed scale and digits per metric: one unit per metric in every closed-loop printout
DISPLAY = {"driving_score": (1.0, 1, ""), "route_completion": (100.0, 1, " (%)"), "success_rate": (100.0, 1, " (%)")}


def load_drive(path) -> dict:
    """The DRIVE.json block of ``path`` (a DRIVE.json, or a closed-loop cache holding one under
    ``closed_loop``); a clear error names the file and the field that is missing."""
    path = Path(path)
    data = read_json(path, "DRIVE.json", "causalvad drive --out")
    drive = data.get("closed_loop", data) if isinstance(data, dict) else None
    if not isinstance(drive, dict) or not isinstance(drive.get("routes"), list) or not drive["routes"]:
        raise ValueError(f"{path}: field 'routes' missing or empty; expected a DRIVE.json from `causalvad drive`")
    for i, route in enumerate(drive["routes"]):
        for key in ("name", "ds", "rc", "success", "infractions"):
            if key not in route:
                raise ValueError(f"{path}: routes[{i}] lacks field {key!r}")
    return drive


def _route_signature(drive: dict) -> dict:
    return {"routes": [r["name"] for r in drive["routes"]], **{k: drive.get(k) for k in ROUTE_KEYS},
            "profile": list(profile_names(drive))}


def check_paired(drives: dict[str, list[tuple[Path, dict]]]) -> int:
    """The number of routes every file shares; an error names the first file whose routes or
    settings differ from the first file's, and the field."""
    first_path, first = next(iter(drives.values()))[0]
    want = _route_signature(first)
    for entries in drives.values():
        for path, drive in entries:
            got = _route_signature(drive)
            for key, value in want.items():
                if got[key] != value:
                    shown = "the route names or their order" if key == "routes" else f"{got[key]!r} (expected {value!r})"
                    raise ValueError(f"{path}: field {key!r} differs from {first_path}: {shown}; "
                                     "only runs on the same routes and settings are compared")
    return len(want["routes"])


def route_values(drive: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per route (R,) value and weight of every metric (weight: 1, or the route's PDMS frames)."""
    routes = drive["routes"]
    ones = np.ones(len(routes))
    out = {"driving_score": (np.array([r["ds"] for r in routes], float), ones),
           "route_completion": (np.array([r["rc"] for r in routes], float), ones),
           "success_rate": (np.array([float(r["success"]) for r in routes]), ones),
           "collisions_per_route": (np.array([sum(i["kind"] in COLLISIONS for i in r["infractions"]) for r in routes], float),
                                    ones)}
    frames = np.array([(r.get("pdms") or {}).get("num_frames", 0) for r in routes], float)
    if frames.sum() > 0:
        for key in PDMS_METRICS:
            x = np.array([(r.get("pdms") or {}).get(key, np.nan) for r in routes], float)
            out[key] = (np.where(frames > 0, x, np.nan), frames)
    return out


def _estimand(per_seed: list[dict], metric: str) -> Estimand | None:
    if any(metric not in v for v in per_seed):
        return None
    x = np.stack([v[metric][0] for v in per_seed])
    w = np.stack([v[metric][1] for v in per_seed])
    return ratio(x, w)


def compare_drives(planners: dict[str, list], reference: str, n_boot: int = DEFAULT_REPLICATES, seed: int = 0,
                   allow_mismatch: bool = False) -> dict:
    """``planners``: name -> DRIVE.json paths (one per seed). Returns {'routes', 'reference',
    'planners': {name: {'seeds', 'files', 'perturb', 'metrics': {metric: interval (+ 'difference' for a
    non-reference planner)}}}, 'world_check'}. Files driven on different worlds (their recorded
    ``world_fingerprint``) are an error unless ``allow_mismatch`` (then recorded in 'world_check')."""
    if reference not in planners:
        raise ValueError(f"--reference {reference!r} is not among the planners ({', '.join(planners)})")
    drives = {name: [(Path(p), load_drive(p)) for p in paths] for name, paths in planners.items()}
    world_check = check_same_records({str(path): record_of(d) for entries in drives.values() for path, d in entries},
                                     "world", allow_mismatch=allow_mismatch)
    return {**compare_loaded(drives, reference, n_boot, seed), "world_check": world_check}


def compare_loaded(drives: dict[str, list[tuple[Path, dict]]], reference: str, n_boot: int = DEFAULT_REPLICATES,
                   seed: int = 0) -> dict:
    """``compare_drives`` on drives already read: name -> [(file, DRIVE.json block)], one per seed
    (the closed-loop tables hold theirs in memory; the files only name them)."""
    if reference not in drives:
        raise ValueError(f"reference {reference!r} is not among the planners ({', '.join(drives)})")
    routes = check_paired(drives)
    values = {name: [route_values(d) for _, d in entries] for name, entries in drives.items()}
    ref = {m: _estimand(values[reference], m) for m in ROUTE_METRICS + PDMS_METRICS}
    out = {"routes": routes, "reference": reference, "bootstrap": n_boot, "planners": {}}
    for name, per_seed in values.items():
        metrics = {}
        for metric in ROUTE_METRICS + PDMS_METRICS:
            est = _estimand(per_seed, metric)
            if est is None:
                continue
            cell = interval(est, n_boot, seed)
            if name != reference and ref[metric] is not None:
                cell["difference"] = difference_interval(est, ref[metric], n_boot, seed)
            metrics[metric] = cell
        out["planners"][name] = {"seeds": len(per_seed), "files": [str(p) for p, _ in drives[name]],
                                 "perturb": [d.get("perturb") for _, d in drives[name]], "metrics": metrics}
    return out


def as_comparison(result: dict) -> dict:
    """``compare_drives``' result in ``audit.compare``'s shape, so ``eval.verdicts`` can judge it:
    {'reference', 'seeds': {name: S}, 'metrics': {'closed_loop/<metric>': {name: {'mean', 'diff',
    'frames' (routes)}}}}; the reference's 'diff' is None."""
    metrics: dict = {}
    for name, planner in result["planners"].items():
        for metric, cell in planner["metrics"].items():
            diff = cell.get("difference")
            metrics.setdefault(f"closed_loop/{metric}", {})[name] = {
                "mean": cell["value"], "diff": None if diff is None else {"value": diff["value"], "ci": diff["ci"]},
                "frames": result["routes"]}
    return {"reference": result["reference"], "seeds": {n: p["seeds"] for n, p in result["planners"].items()},
            "metrics": metrics}


def _cell(c: dict, scale: float, digits: int) -> str:
    lo, hi = c["ci"]
    text = f"{c['value'] * scale:.{digits}f}"
    return text if lo is None else f"{text} [{lo * scale:.{digits}f}, {hi * scale:.{digits}f}]"


def starrable(routes: int) -> bool:
    """Whether a comparison over ``routes`` routes may star a difference (``MIN_STAR_ROUTES``)."""
    return int(routes) >= MIN_STAR_ROUTES


def difference_text(c: dict, scale: float, digits: int, mark: bool = True) -> str:
    """'+1.2 [+0.3, +2.0] *' for a difference {'value', 'ci'} ('*': the interval excludes 0 and
    is not degenerate, i.e. its ends differ)."""
    lo, hi = c["ci"]
    text = f"{c['value'] * scale:+.{digits}f}"
    if lo is None:
        return text
    star = " *" if mark and (lo > 0 or hi < 0) and hi > lo else ""
    return f"{text} [{lo * scale:+.{digits}f}, {hi * scale:+.{digits}f}]{star}"


def format_drive_comparison(result: dict) -> str:
    """One line per metric: every planner's value [95 % interval]; the others' difference to the
    reference [interval], '*' where it excludes 0 (never below ``MIN_STAR_ROUTES`` routes: the
    header says so). RC and SR in %, DS 0..100 (``DISPLAY``)."""
    names = list(result["planners"])
    seeds = ", ".join(f"{n}: {p['seeds']}" + (f" (perturb {p['perturb'][0]})" if any(p.get("perturb", [])) else "")
                      for n, p in result["planners"].items())
    mark = starrable(result["routes"])
    stars = ("* where the interval excludes 0" if mark else
             f"no difference starred: {result['routes']} route(s), a star needs at least {MIN_STAR_ROUTES}")
    lines = [f"{result['routes']} routes, paired; seeds {seeds}; 95 % intervals ({result['bootstrap']} bootstrap replicates, "
             f"routes shared, seeds per planner); differences to {result['reference']}, {stars}"]
    for metric in ROUTE_METRICS + PDMS_METRICS:
        cells = []
        for name in names:
            cell = result["planners"][name]["metrics"].get(metric)
            if cell is None:
                continue
            s, d, unit = DISPLAY.get(metric, (1.0, 3, ""))
            text = f"{name} {_cell(cell, s, d)}"
            if "difference" in cell:
                text += f" (Δ {difference_text(cell['difference'], s, d, mark=mark)})"
            cells.append(text)
        if cells:
            lines.append(f"  {metric}{unit}: " + "; ".join(cells))
    return "\n".join(lines)
