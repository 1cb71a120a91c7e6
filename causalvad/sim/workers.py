"""Closed-loop rollouts on several CPU cores: routes sharded over worker processes.

A route's record depends only on the route and on the planner's answers (``sim.vector``), so
sharding changes nothing in DRIVE.json: worker w of W drives the routes at positions w, w+W,
... (each with its own planner, loaded from the same spec, and ``drive_many``), the parent puts
the records back in route order. Processes are started with ``spawn`` (no fork of a process
holding OpenMP / torch threads); each worker uses ``threads`` torch threads (the parent's share).
"""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def drive_shard(job: dict) -> list[tuple[int, dict, list]]:
    """One worker's routes -> [(position, record, PDMS frames)]. ``job``: world, split, spec,
    data_dir, perturb, seed, indices [(position, route index)], duration_s, threads, video,
    video_dir, rules (the driving profile), and ``drive_many`` keyword arguments under 'options'."""
    import torch  # heavy: torch

    from causalvad.sim.planners import make_planner  # heavy: scipy, shapely, torch
    from causalvad.sim.routes import draw_route  # heavy: scipy, shapely
    from causalvad.sim.vector import drive_many  # heavy: scipy, shapely, torch

    torch.set_num_threads(int(job["threads"]))
    world, split = job["world"], job["split"]
    planner, _ = make_planner(job["spec"], job["data_dir"], None, perturb=job["perturb"], seed=job["seed"])
    positions = [p for p, _ in job["indices"]]
    makers = [lambda i=i: draw_route(world, split, i, job["duration_s"], rules=job.get("rules")) for _, i in job["indices"]]
    videos: dict[int, str] = {}

    def on_done(local, env, rec):
        position = positions[local]
        if job["video_dir"] is not None and position < job["video"]:
            from causalvad.sim.video import write_route_video  # heavy: scipy, shapely  # heavy: scipy, shapely

            videos[position] = str(write_route_video(env, Path(job["video_dir"]) / f"{env.route.name}.gif"))

    done = drive_many(world, split, planner, makers, on_done=on_done, **job["options"])
    out = []
    for position, (rec, frames) in zip(positions, done):
        if position in videos:
            rec["video"] = videos[position]
        out.append((position, rec, frames))
    return out


def drive_sharded(jobs: list[dict], workers: int) -> list[tuple[int, dict, list]]:
    """Run ``drive_shard`` jobs on ``workers`` processes -> their results, sorted by position."""
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        parts = list(pool.map(drive_shard, jobs))
    return sorted((item for part in parts for item in part), key=lambda item: item[0])


def shard_jobs(base: dict, indices: list[int], workers: int, threads: int) -> list[dict]:
    """Route indices (position p holds route indices[p]) dealt round-robin to ``workers`` jobs."""
    pairs = list(enumerate(indices))
    return [{**base, "indices": pairs[w::workers], "threads": threads} for w in range(workers) if pairs[w::workers]]
