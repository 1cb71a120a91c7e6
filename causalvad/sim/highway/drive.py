"""`causalvad drive --sim highway:ENV`: drive a planner zero-shot in highway-env -> DRIVE.json.

DRIVE.json has the world's closed-loop schema (``sim.drive``): planner, planner_record, split
(``highway:ENV``), reactive (true: highway-env's traffic reacts), perturb, replan_hz, world_seed
(of the world whose sensor model renders the raster), routes (one record per episode, see
``episode.HighwayEpisode.record``: rc, ds, penalty, success, infractions, plus collision,
arrived, progress_m, off_road, seed), driving (``sim.driving_score.aggregate``), pdms
({"num_frames": 0}: NAVSIM's PDMS needs an expert log and non-reactive replay highway-env does
not have), and ``highway`` (the per-environment summary: collision_rate, arrival_rate,
mean_progress_m, off_road_rate, success_rate, driving_score, route_completion, seeds).

Episode i is highway-env's ``reset(seed=first_episode + i)``: the same for every planner.
Planners: a run (its last.pt, ``eval.planners.load_planner``), constant-velocity, ego-mlp,
always-brake (``sim.planners.make_planner``), and ``expert``: highway-env's own IDM/MOBIL ego
(``vehicle.install_expert_ego``), the reference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.sim.drive import progress_label, round_floats
from causalvad.sim.driving_score import aggregate
from causalvad.sim.highway import HIGHWAY_ENV_VERSION
from causalvad.sim.highway.episode import HighwayEpisode
from causalvad.sim.highway.scenarios import ABILITIES, scenario
from causalvad.sim.highway.video import write_episode_video

SIM_PREFIX = "highway:"


def parse_sim(spec: str) -> str:
    """``highway:ENV`` -> ENV (validated)."""
    if not str(spec).startswith(SIM_PREFIX):
        raise ValueError(f"--sim {spec!r}: expected highway:ENV (ENV one of intersection-v1, roundabout-v0, merge-v0, highway-v0)")
    env_id = str(spec)[len(SIM_PREFIX):]
    scenario(env_id)
    return env_id


def summarize(records: list[dict], env_id: str) -> dict:
    """The per-environment numbers of a list of episode records."""
    mean = lambda key: float(np.mean([float(r[key]) for r in records])) if records else None  # noqa: E731
    return {"env": env_id, "highway_env_version": HIGHWAY_ENV_VERSION, "episodes": len(records),
            "seeds": [r["seed"] for r in records], "collision_rate": mean("collision"), "arrival_rate": mean("arrived"),
            "mean_progress_m": mean("progress_m"), "off_road_rate": float(np.mean([r["off_road"] > 0 for r in records])) if records else None,
            "success_rate": mean("success"), "driving_score": mean("ds"), "route_completion": mean("rc")}


def drive_episode(episode, planner, seed: int, index: int) -> dict:
    """Drive one episode closed loop -> its record (``episode`` keeps its frames for a video)."""
    sample = episode.reset(seed, index=index)
    if planner is not None:
        planner.reset()
    while episode.ended is None:
        sample = episode.step(None if planner is None else planner(sample))
    return episode.record()


def run_highway_drive(world, env_id: str, planner_spec: str, data_dir=None, episodes: int = 10, first_episode: int = 0,
                      perturb: dict | None = None, replan_hz: float = 2.0, video: int = 0, video_dir=None,
                      progress: bool = False, seed: int = 0, weather: float = 0.0) -> dict:
    """Everything DRIVE.json holds (see the module doc). ``world``: the WorldConfig whose sensor
    model renders the raster (grid, noise, dropout: the planner's training world's);
    ``data_dir``: its store (the ego-MLP trains on its train split)."""
    from causalvad.sim.planners import make_planner  # heavy: torch

    if episodes < 1:
        raise ValueError(f"--episodes {episodes}: expected at least 1")
    cfg = world
    expert = str(planner_spec) == "expert"
    if expert:
        if perturb:
            raise ValueError("--perturb acts on what a planner reads; the expert (highway-env's IDM/MOBIL ego) reads no ego status")
        planner, record = None, {"expert": "highway-env IDMVehicle (IDM + MOBIL) on the ego's route"}
    else:
        if perturb and planner_spec == "always-brake":
            raise ValueError("--perturb acts on what a planner reads; always-brake reads no ego status")
        # A run reads no store here (eval.planners only records the folder); the ego-MLP needs one.
        store = data_dir if data_dir is not None or planner_spec == "ego-mlp" else "."
        planner, record = make_planner(planner_spec, store, None, perturb=perturb, seed=seed)
    episode = HighwayEpisode(env_id, cfg, expert=expert, replan_hz=replan_hz, weather=weather)
    iterator = range(first_episode, first_episode + episodes)
    if progress:
        iterator = tqdm(iterator, desc=f"drive {progress_label(planner_spec)} in highway-env {env_id}", unit="episode")
    records = []
    for i in iterator:
        rec = drive_episode(episode, planner, seed=i, index=i)
        if video_dir is not None and i - first_episode < video:
            rec["video"] = str(write_episode_video(episode, Path(video_dir) / f"{rec['name']}.gif"))
        records.append(rec)

    return round_floats({
        "planner": str(planner_spec), "planner_record": record, "split": SIM_PREFIX + env_id, "sim": SIM_PREFIX + env_id,
        "reactive": True, "perturb": perturb, "replan_hz": replan_hz, "world_seed": cfg.seed, "pdms_every_s": 0.0,
        "weather": weather, "routes": records, "driving": aggregate(records, ABILITIES), "pdms": {"num_frames": 0},
        "highway": summarize(records, env_id),
    })


def format_highway(result: dict) -> str:
    h = result["highway"]
    """The highway-env line: rates in %, DS on 0..100, as the highway table prints them."""
    return (f"  highway-env {h['env']}: collision {100 * h['collision_rate']:.1f} %  arrival {100 * h['arrival_rate']:.1f} %  "
            f"progress {h['mean_progress_m']:.1f} m  off-road {100 * h['off_road_rate']:.1f} %  SR {100 * h['success_rate']:.1f} %  "
            f"DS {h['driving_score']:.1f}  ({h['episodes']} episodes, seeds {h['seeds'][0]}..{h['seeds'][-1]})")
