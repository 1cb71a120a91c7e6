"""PDMS on a route's key frames, NAVSIM's protocol: from the *logged* state at each scored frame,
the planner's plan is tracked open loop for 4 s at 10 Hz (``controller.track``; past the plan's
3 s it continues at its last segment's speed: every planner here plans 3 s, so the 4th second
is that continuation, ``profile.PDMS_HORIZON``) while the agents replay their logs; the expert's
logged 4 s from the same state is the reference planner (NAVSIM's PDM-Closed). The inputs
follow the ``PdmsRules`` given (``sim.profile``; default ``navsim-v1``): the comfort's lateral
acceleration is 0 for both rollouts (NAVSIM's simulated states carry none) or, under
``legacy``, speed x yaw rate.

The observation of a frame is rendered from the log (the ego is the expert there), exactly as a
stored sample of the world would be; a temporal model starts each frame afresh (frames are
scored independently, as NAVSIM's are).
"""

from __future__ import annotations

import numpy as np

from causalvad.sim.controller import EgoState, track
from causalvad.sim.observe import render_observation
from causalvad.sim.pdms import Agents, Rollout, pdm_score
from causalvad.sim.profile import PdmsRules, pdms_rules
from causalvad.sim.roadmap import RoadGeometry

HORIZON_S = 4.0
TTC_TAIL_STEPS = 9  # TTC looks 0.9 s past the rollout's last state


def lateral_accel(speed: np.ndarray, yaw_rate: np.ndarray, rules: PdmsRules) -> np.ndarray:
    """(T,) m/s^2: the comfort's lateral-acceleration input (0, or speed x yaw rate)."""
    speed, yaw_rate = np.asarray(speed, float), np.asarray(yaw_rate, float)
    return speed * yaw_rate if rules.lat_accel == "v_omega" else np.zeros_like(speed)


def rollout_of(states: list[EgoState], dt: float, rules: PdmsRules | str | None = None) -> Rollout:
    """States -> a ``Rollout``, the lateral acceleration as ``rules`` feeds it (default navsim-v1: 0)."""
    rules = pdms_rules(rules)
    speed = np.array([s.speed for s in states])
    return Rollout(np.array([s.xy for s in states]), np.array([s.yaw for s in states]), speed,
                   np.array([s.accel for s in states]), lateral_accel(speed, np.array([s.yaw_rate for s in states]), rules), dt)


def frame_steps(route, every_s: float) -> list[int]:
    """Sim steps of the scored frames: every ``every_s`` s from the hand-over, while the log holds
    the 4 s rollout and TTC's look-ahead, and not past the goal."""
    dt = route.dt
    horizon = int(round(HORIZON_S / dt))
    last = min(route.goal_step, route.sim.ego.xy.shape[0] - 1 - horizon - TTC_TAIL_STEPS)
    stride = max(1, int(round(every_s / dt)))
    return list(range(route.start_step, last + 1, stride))


def frame_observations(route, world, every_s: float = 2.0) -> list[tuple[int, object]]:
    """[(sim step, DrivingSample rendered from the log)] of the route's scored frames."""
    log = route.sim
    log_s = log.scene.route.project(log.ego.xy)[0]
    cache: dict = {}
    return [(k, render_observation(log, log.ego, log.tracks, k, world, route.split, route.name + "-pdms", route.sensor_seed,
                                   10_000 + n, log_s, cache)) for n, k in enumerate(frame_steps(route, every_s))]


def expert_context(route, k: int) -> tuple:
    """What the expert planner reads at a scored frame: the log's ego and agents at step k."""
    return route, route.sim.ego, route.sim.tracks, k


def score_frame(route, k: int, plan: np.ndarray, road: RoadGeometry, rules: PdmsRules | str | None = None) -> dict:
    """The PDMS record of the plan (6,2) (ego frame of the logged state at sim step k, m) under
    ``rules`` (default navsim-v1)."""
    rules = pdms_rules(rules)
    log = route.sim
    dt = route.dt
    horizon = int(round(HORIZON_S / dt))
    tr = log.tracks
    e = log.ego
    state = EgoState(float(e.xy[k, 0]), float(e.xy[k, 1]), float(e.yaw[k]), float(e.speed[k]), float(e.accel[k - 1]),
                     float(e.yaw_rate[k - 1]))
    roll = rollout_of(track(plan, state, horizon, dt), dt, rules)
    span = slice(k, k + horizon + 1)
    reference = Rollout(e.xy[span], e.yaw[span], e.speed[span], e.accel[span], lateral_accel(e.speed[span], e.yaw_rate[span], rules), dt)
    ahead = slice(k, k + horizon + 1 + TTC_TAIL_STEPS)
    agents = Agents(tr.xy[:, ahead], tr.yaw[:, ahead], tr.speed[:, ahead], tr.size, tr.labels)
    score = pdm_score(roll, agents, road, log.scene.route, reference, rules)
    return {"time_s": round(k * dt, 2), **{key: score[key] for key in
            ("pdms", "nc", "dac", "ttc", "ep", "comfort", "progress_m", "reference_progress_m",
             "collision_time_s", "ttc_time_s", "comfort_bounds")}}


def score_route_frames(route, planner, world, every_s: float = 2.0, road: RoadGeometry | None = None,
                       rules: PdmsRules | str | None = None) -> list[dict]:
    """[per-frame PDMS record] over ``frame_steps(route, every_s)``, one planner call per frame
    (the serial path; ``sim.vector`` batches the same frames). ``planner(sample)`` -> (6,2); the
    expert planner (``planners.ExpertPlanner``) is asked through ``expert_plan`` on the log."""
    from causalvad.sim.planners import ExpertPlanner, expert_plan  # heavy: torch

    road = road or RoadGeometry(route.sim.scene.road)
    frames = []
    for k, sample in frame_observations(route, world, every_s):
        planner.reset()
        plan = expert_plan(*expert_context(route, k)) if isinstance(planner, ExpertPlanner) else planner(sample)
        frames.append(score_frame(route, k, plan, road, rules))
    return frames
