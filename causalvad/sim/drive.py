"""`causalvad drive`: drive a planner over a split's routes, score DS / SR and PDMS -> DRIVE.json.

DRIVE.json: {planner, planner_record, split, reactive, perturb, replan_hz, world_seed, profile
(the driving and PDMS rules, every field: ``profile.profile_record``; a file without it was
scored by the ``legacy`` rules), routes: [per route: name, index, road_type, maneuver,
abilities, duration_s, length_m, end, end_time_s, rc, ds, penalty, success, outside_share
(not under legacy), infractions [{kind, time_s, xy, ...}], contacts, pdms {mean sub-scores,
num_frames}], driving (``driving_score.aggregate``), pdms (``pdms.aggregate_pdms`` over every
scored frame), planner_batch, inertia (when run)}. Nothing
in it depends on the wall clock or on ``--batch`` (the routes in flight, ``sim.vector``): the same
command gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.jsonfile import write_json
from causalvad.sim.driving_score import aggregate
from causalvad.sim.pdms import aggregate_pdms
from causalvad.sim.profile import driving_rules, pdms_rules, profile_names, profile_record
from causalvad.sim.routes import ABILITIES, draw_route
from causalvad.sim.video import write_route_video
from causalvad.sim.workers import drive_sharded, shard_jobs


def round_floats(x):
    """``x`` with every float (in nested dicts and lists) rounded to 6 decimals and numpy scalars
    made plain Python: DRIVE.json's bytes do not depend on the last bits of a sum."""
    if isinstance(x, float):
        return round(x, 6)
    if isinstance(x, dict):
        return {k: round_floats(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [round_floats(v) for v in x]
    if isinstance(x, (np.floating,)):
        return round(float(x), 6)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def progress_label(planner_spec) -> str:
    """A planner's name for a progress bar: a spec's last path part ('runs/vad-s0' -> 'vad-s0',
    'ego-mlp' as it is), an object's ``label`` or ``spec`` attribute, else its class name."""
    if isinstance(planner_spec, (str, Path)):
        return Path(str(planner_spec).rstrip("/")).name or str(planner_spec)
    for attr in ("label", "spec"):
        value = getattr(planner_spec, attr, None)
        if isinstance(value, (str, Path)) and str(value):
            return progress_label(str(value))
    return type(planner_spec).__name__


def drive_route(env, planner, route) -> dict:
    """Drive one route closed loop, one planner call per step (the serial path) -> its record;
    the env keeps its history for a video."""
    from causalvad.sim.vector import route_record  # heavy: torch

    obs, info = env.reset(options={"route_object": route})
    planner.reset()
    while True:
        plan = planner(env.sample)
        obs, reward, terminated, truncated, info = env.step(plan)
        if terminated or truncated:
            break
    return route_record(env, route, info)


def run_drive(world, split: str, planner_spec, data_dir=None, routes: int = 10, reactive: bool = False,
              perturb: dict | None = None, replan_hz: float = 2.0, pdms_every_s: float = 2.0, first_route: int = 0,
              video: int = 0, video_dir=None, progress: bool = False, duration_s=None, seed: int = 0,
              batch: int = 8, planner_batch: int | None = None, workers: int = 1, profile=None, pdms_profile=None,
              label: str | None = None) -> dict:
    """Everything DRIVE.json holds (see the module doc).

    ``profile``: the driving rules (``profile.DrivingRules`` or a preset name: bench2drive, the
    default, or legacy); ``pdms_profile``: the PDMS rules (navsim-v1, the default,
    navsim-v1-box or legacy).

    ``planner_spec``: a ``--checkpoint`` spec, or a planner object with ``plan_batch`` (then
    ``perturb`` and ``seed`` are the caller's business). ``batch``: routes in flight
    (``sim.vector``; does not change the result); ``planner_batch``: live slots per planner
    forward (default ``planners.PLANNER_BATCH`` = 1: every query alone, the serial path). It is
    recorded, since a learned planner's plans differ in the last float bits between sizes.
    ``workers`` > 1: routes sharded over that many processes (``sim.workers``; a spec only).
    ``label``: the planner's name on the progress bar (default ``progress_label``).
    """
    from causalvad.sim.planners import PLANNER_BATCH, make_planner  # heavy: torch
    from causalvad.sim.vector import drive_many  # heavy: torch

    if routes < 1:
        raise ValueError(f"--routes {routes}: expected at least 1")
    if workers < 1:
        raise ValueError(f"--workers {workers}: expected at least 1")
    planner_batch = PLANNER_BATCH if planner_batch is None else int(planner_batch)
    rules, prules = driving_rules(profile), pdms_rules(pdms_profile)
    if isinstance(planner_spec, str) or isinstance(planner_spec, Path):
        planner_spec = str(planner_spec)
        if perturb and planner_spec in ("expert", "always-brake"):
            raise ValueError(f"--perturb acts on what a planner reads; {planner_spec} reads no ego status")
        planner, record = make_planner(planner_spec, data_dir, None, perturb=perturb, seed=seed)
        name = planner_spec
    else:
        planner, record, name = planner_spec, {"object": type(planner_spec).__name__}, type(planner_spec).__name__
    bar = None
    if progress:
        bar = tqdm(total=routes, desc=f"drive {label or progress_label(planner_spec)} on {split}", unit="route")
    videos: dict[int, str] = {}

    def on_done(position, env, rec):
        if video_dir is not None and position < video:
            videos[position] = str(write_route_video(env, Path(video_dir) / f"{env.route.name}.gif"))

    indices = list(range(first_route, first_route + routes))
    options = dict(reactive=reactive, replan_hz=replan_hz, duration_s=duration_s, pdms_every_s=pdms_every_s, batch=batch,
                   planner_batch=planner_batch, pdms_rules=prules)
    if workers > 1:
        if not isinstance(planner_spec, str):
            raise ValueError("workers > 1 needs a planner spec (each worker loads its own planner), not a planner object")
        import torch  # heavy: torch

        base = {"world": world, "split": split, "spec": planner_spec, "data_dir": data_dir, "perturb": perturb, "seed": seed,
                "duration_s": duration_s, "video": video, "video_dir": video_dir, "options": options, "rules": rules}
        jobs = shard_jobs(base, indices, workers, max(1, torch.get_num_threads() // workers))
        done, videos = [], {}
        for position, rec, frames in drive_sharded(jobs, workers):
            done.append((rec, frames))
            if "video" in rec:
                videos[position] = rec.pop("video")
        if bar is not None:
            bar.update(routes)
    else:
        makers = [lambda i=i: draw_route(world, split, i, duration_s, rules=rules) for i in indices]
        done = drive_many(world, split, planner, makers, on_done=on_done, progress=bar, **options)
    if bar is not None:
        bar.close()
    return drive_result(name, record, split, reactive, perturb, replan_hz, world.seed, pdms_every_s, planner_batch,
                        rules, prules, done, videos)


def drive_result(name: str, record: dict, split: str, reactive: bool, perturb, replan_hz: float, world_seed: int,
                 pdms_every_s: float, planner_batch, rules, prules, done: list, videos: dict | None = None) -> dict:
    """DRIVE.json from the driven routes ``done`` ([(route record, PDMS frame records)] in route
    order): the one writer of `causalvad drive` and of an externally driven rollout (``sim.rollout``)."""
    records, all_frames = [], []
    for position, (rec, frames) in enumerate(done):
        if videos and position in videos:
            rec["video"] = videos[position]
        rec["pdms"] = aggregate_pdms(frames)
        all_frames += frames
        records.append(rec)
    return round_floats({
        "planner": name, "planner_record": record, "split": split, "reactive": bool(reactive),
        "perturb": perturb, "replan_hz": replan_hz, "world_seed": world_seed, "pdms_every_s": pdms_every_s,
        "planner_batch": planner_batch, "profile": profile_record(rules, prules),
        "routes": records, "driving": aggregate(records, ABILITIES, rules), "pdms": aggregate_pdms(all_frames),
    })


def write_drive_json(path, result: dict) -> None:
    write_json(path, result, indent=1, sort_keys=True)


def format_drive(result: dict) -> str:
    """The printed summary of one DRIVE.json (the world's closed loop or highway-env's): DS on
    0..100, RC, SR and every other rate in % (DRIVE.json stores them as fractions)."""
    d, p = result["driving"], result["pdms"]
    lines = [f"closed loop: {result['planner']} on {result['split']} ({d['num_routes']} routes, "
             f"{'reactive' if result['reactive'] else 'non-reactive'}, perturb {result['perturb']}"
             + (", rules {} / PDMS {}".format(*profile_names(result)) if "profile" in result else "") + ")",
             f"  DS {d['driving_score']:.1f}  RC {100 * d['route_completion']:.1f} %  SR {100 * d['success_rate']:.1f} %  "
             f"infractions/route " + ", ".join(f"{k} {v:.2f}" for k, v in d["infractions_per_route"].items() if v)]
    if p.get("num_frames"):
        lines.append(f"  PDMS {p['pdms']:.4f}  NC {p['nc']:.3f}  DAC {p['dac']:.3f}  TTC {p['ttc']:.3f}  EP {p['ep']:.3f}  "
                     f"C {p['comfort']:.3f}  ({p['num_frames']} frames)")
    abilities = {k: v for k, v in d.get("abilities", {}).items() if v["num_routes"]}
    if abilities:
        lines.append("  ability success (%): " + ", ".join(f"{k} {100 * v['success_rate']:.1f} ({v['num_routes']} routes)"
                                                         for k, v in abilities.items()))
    if "inertia" in result:
        i = result["inertia"]
        lines.append(f"  inertia: started within 3 s {100 * i['start_rate']:.1f} % of {i['num_routes']} routes, "
                     f"false starts (off before the lead) {100 * i['false_start_rate']:.1f} %, "
                     f"mean time to start {i['mean_time_to_start_s']} s")
    return "\n".join(lines)
