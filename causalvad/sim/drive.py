"""`causalvad drive`: drive a planner over a split's routes, score DS / SR and PDMS -> DRIVE.json.

DRIVE.json: {planner, planner_record, split, reactive, perturb, replan_hz, world_seed, routes:
[per route: name, index, road_type, maneuver, abilities, duration_s, length_m, end, end_time_s,
rc, ds, penalty, success, infractions [{kind, time_s, xy, ...}], contacts, pdms {mean
sub-scores, num_frames}], driving (``driving_score.aggregate``), pdms
(``pdms.aggregate_pdms`` over every scored frame), inertia (when run)}. Nothing in it depends
on the wall clock: the same command gives the same bytes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from causalvad.sim.driving_score import aggregate, route_score
from causalvad.sim.pdms import aggregate_pdms
from causalvad.sim.routes import ABILITIES, draw_route


def _round(x):
    if isinstance(x, float):
        return round(x, 6)
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v) for v in x]
    if isinstance(x, (np.floating,)):
        return round(float(x), 6)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def drive_route(env, planner, route) -> dict:
    """Drive one route closed loop -> its record (and the env keeps its history for a video)."""
    obs, info = env.reset(options={"route_object": route})
    planner.reset()
    while True:
        plan = planner(env.sample)
        obs, reward, terminated, truncated, info = env.step(plan)
        if terminated or truncated:
            break
    mon = env.monitor
    score = route_score(mon.route_completion, mon.infractions)
    lat = route.sim.scene.latents
    return {"name": route.name, "index": route.index, "road_type": lat.road_type, "maneuver": lat.maneuver,
            "abilities": list(route.abilities), "duration_s": route.duration_s, "length_m": route.length_m,
            "end": info["end"], "end_time_s": info["time_s"], **score, "infractions": mon.infractions,
            "contacts": mon.contacts}


def run_drive(world, split: str, planner_spec: str, data_dir=None, routes: int = 10, reactive: bool = False,
              perturb: dict | None = None, replan_hz: float = 2.0, pdms_every_s: float = 2.0, first_route: int = 0,
              video: int = 0, video_dir=None, progress: bool = False, duration_s=None, seed: int = 0) -> dict:
    """Everything DRIVE.json holds (see the module doc)."""
    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.pdms_frames import score_route_frames
    from causalvad.sim.planners import make_planner

    if routes < 1:
        raise ValueError(f"--routes {routes}: expected at least 1")
    env = DrivingEnv(world, split, reactive=reactive, replan_hz=replan_hz, duration_s=duration_s)
    planner, record = make_planner(planner_spec, data_dir, env, perturb=perturb, seed=seed)
    if perturb and planner_spec in ("expert", "always-brake"):
        raise ValueError(f"--perturb acts on what a planner reads; {planner_spec} reads no ego status")
    records, all_frames = [], []
    iterator = range(first_route, first_route + routes)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"drive {planner_spec} on {split}", unit="route")
    for i in iterator:
        route = draw_route(world, split, i, duration_s)
        rec = drive_route(env, planner, route)
        if video_dir is not None and i - first_route < video:
            from causalvad.sim.video import write_route_video

            rec["video"] = str(write_route_video(env, Path(video_dir) / f"{route.name}.gif"))
        frames = score_route_frames(route, planner, world, every_s=pdms_every_s, road=env.road) if pdms_every_s > 0 else []
        all_frames += frames
        rec["pdms"] = aggregate_pdms(frames)
        records.append(rec)
    return _round({
        "planner": planner_spec, "planner_record": record, "split": split, "reactive": bool(reactive),
        "perturb": perturb, "replan_hz": replan_hz, "world_seed": world.seed, "pdms_every_s": pdms_every_s,
        "routes": records, "driving": aggregate(records, ABILITIES), "pdms": aggregate_pdms(all_frames),
    })


def write_drive_json(path, result: dict) -> None:
    from causalvad.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(result, indent=1, sort_keys=True) + "\n")
