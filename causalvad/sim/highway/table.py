"""The zero-shot table in highway-env (the paper's zero-shot claim, on a simulator we did not write).

    from causalvad.sim.highway.table import highway_table
    table = highway_table({"VAD": [(0, "runs/vad-s0"), (1, "runs/vad-s1")],
                           "CausalVAD": [(0, "runs/causalvad-s0")],
                           "constant velocity": [(0, "constant-velocity")],
                           "ego-MLP": [(0, "ego-mlp")],
                           "IDM/MOBIL (highway-env)": [(0, "expert")]},
                          episodes=10, out=Path("OUT/highway/HIGHWAY.json"), data_dir="OUT/world")

``planners``: table row -> [(seed, spec)]; spec is what ``drive --checkpoint`` takes (a run
folder, constant-velocity, ego-mlp, always-brake, expert); the seed is the run's training seed
(the ego-MLP's seed for ``ego-mlp``). Every (row, seed) drives ``episodes`` episodes (highway-env
seeds ``first_episode`` ...) in every environment of ``envs`` under every ego-velocity
perturbation of ``perturbs`` (none, x0, 100 m/s by default; planners that read no ego status,
the expert and always-brake, are driven once and their numbers repeated). A cell is the mean
+- std over the row's seeds of the per-seed means over episodes.

Writes ``out`` (JSON: rows, the markdown table), ``out`` with suffix .md, and each drive's
DRIVE.json in ``<out stem>_drives/`` (atomically); an interrupted table resumes from those files
(a drive made with other settings is driven again). ``data_dir``: the world store the planners
were trained on (its recorded WorldConfig renders the raster; the ego-MLP trains on its train
split); without it the default WorldConfig's sensor model is used and ego-mlp is refused.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from causalvad.atomic import atomic_write_text
from causalvad.filenames import seed_stem
from causalvad.jsonfile import write_json
from causalvad.sim.drive import write_drive_json
from causalvad.sim.highway import HIGHWAY_ENV_VERSION
from causalvad.sim.highway.drive import run_highway_drive
from causalvad.sim.highway.scenarios import SCENARIOS
from causalvad.world.config import WorldConfig
from causalvad.world.pairs_store import read_world_config

ENVS = tuple(SCENARIOS)
PERTURBS = (None, {"factor": 0.0}, {"fixed_mps": 100.0})
METRICS = ("driving_score", "success_rate", "route_completion", "collision_rate", "arrival_rate", "mean_progress_m", "off_road_rate")
BLIND = ("expert", "always-brake")  # read no ego status: one drive serves every perturbation


def perturb_name(perturb: dict | None) -> str:
    if not perturb:
        return "none"
    return f"x{perturb['factor']:g}" if "factor" in perturb else f"{perturb['fixed_mps']:g}mps"


def _mean_std(values: list) -> dict:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "n": len(vals)}


def highway_table(planners: dict[str, list[tuple[int, str]]], episodes: int, out: Path, *, data_dir=None,
                  envs: tuple = ENVS, perturbs: tuple = PERTURBS, first_episode: int = 0, progress: bool = False) -> dict:
    """Drive every (row, seed) in every env x perturbation -> the table (see the module doc)."""
    if not planners:
        raise ValueError("highway_table: no planners given; expected {row name: [(seed, spec), ...]}")
    for name, runs in planners.items():
        if not runs or not all(isinstance(r, (tuple, list)) and len(r) == 2 for r in runs):
            raise ValueError(f"highway_table: planners[{name!r}] = {runs!r}; expected a non-empty list of (seed, spec)")
    if data_dir is not None:
        world = read_world_config(data_dir)
    else:
        world = WorldConfig()
    out = Path(out)
    drives_dir = out.parent / f"{out.stem}_drives"
    rows = []
    for env_id in envs:
        for perturb in perturbs:
            for name, runs in planners.items():
                per_seed = []
                for seed, spec in runs:
                    blind = str(spec) in BLIND
                    if blind and perturb:
                        per_seed.append(_find(rows, name, env_id, None, seed))  # same drive as unperturbed
                        continue
                    path = drives_dir / f"{seed_stem(name, seed)}-{env_id}-{perturb_name(perturb)}.json"
                    result = _cached_drive(path, spec, env_id, perturb, episodes, first_episode, world.seed)
                    if result is None:
                        result = run_highway_drive(world, env_id, spec, data_dir=data_dir, episodes=episodes,
                                                   first_episode=first_episode, perturb=perturb, progress=progress, seed=int(seed))
                        write_drive_json(path, result)
                    per_seed.append(result["highway"])
                rows.append({"planner": name, "env": env_id, "perturb": perturb_name(perturb), "seeds": [s for s, _ in runs],
                             "per_seed": per_seed, **{m: _mean_std([h[m] for h in per_seed]) for m in METRICS}})
    table = {"episodes": episodes, "first_episode": first_episode, "envs": list(envs),
             "perturbations": [perturb_name(p) for p in perturbs], "data_dir": None if data_dir is None else str(data_dir),
             "rows": rows, "markdown": markdown(rows)}
    write_json(out, table, indent=1, sort_keys=True)
    atomic_write_text(out.with_suffix(".md"), table["markdown"] + "\n")
    return table


def _cached_drive(path: Path, spec, env_id: str, perturb, episodes: int, first_episode: int, world_seed: int) -> dict | None:
    """The DRIVE.json an interrupted table already wrote for this cell, if it was made with these
    settings (planner, environment, perturbation, episode seeds, world, highway-env version)."""
    if not path.is_file():
        return None
    try:
        done = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # not ours to trust: drive it again (the write is atomic, so this is a foreign file)
    h = done.get("highway", {})
    same = (done.get("planner") == str(spec) and done.get("sim") == f"highway:{env_id}" and done.get("perturb") == perturb
            and done.get("world_seed") == world_seed and h.get("highway_env_version") == HIGHWAY_ENV_VERSION
            and h.get("seeds") == list(range(first_episode, first_episode + episodes)))
    return done if same else None


def _find(rows: list, name: str, env_id: str, perturb, seed) -> dict:
    for r in rows:
        if r["planner"] == name and r["env"] == env_id and r["perturb"] == perturb_name(perturb):
            return r["per_seed"][r["seeds"].index(seed)]
    raise RuntimeError(f"highway_table: no unperturbed drive of {name!r} seed {seed} in {env_id} (perturbs must start with None)")


def _cell(stat: dict, scale: float = 1.0, digits: int = 1) -> str:
    if stat["mean"] is None:
        return "-"
    text = f"{stat['mean'] * scale:.{digits}f}"
    return text + (f" ± {stat['std'] * scale:.{digits}f}" if stat["n"] > 1 else "")


def markdown(rows: list) -> str:
    """One line per (env, perturbation, planner): DS, SR %, RC %, collision %, arrival %, progress m."""
    lines = ["| env | ego velocity | planner | DS | SR % | RC % | collision % | arrival % | progress m | off-road % |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['env']} | {r['perturb']} | {r['planner']} | {_cell(r['driving_score'])} | "
                     f"{_cell(r['success_rate'], 100)} | {_cell(r['route_completion'], 100)} | {_cell(r['collision_rate'], 100)} | "
                     f"{_cell(r['arrival_rate'], 100)} | {_cell(r['mean_progress_m'])} | {_cell(r['off_road_rate'], 100)} |")
    return "\n".join(lines)
