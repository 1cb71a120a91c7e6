"""The closed loop's observation: a DrivingSample rendered by the world's own frame builder.

``world.frames.build_frames`` renders key frames of a simulated scene at sim steps
``2 s + 0.5 s k``; here the scene's arrays are *windowed* so that the frame it renders falls on
any sim step of the closed loop (the window starts 2.5 s before it, so the CAN bus measures its
translation and yaw change from the state 0.5 s earlier, as in the stored samples; at the first
observation of a route, 2 s in, it starts 2 s before and the CAN bus deltas are 0, as at a stored
scene's first key frame).

What differs from a stored sample, by necessity:
* the ego arrays up to ``step`` are the *simulated* ego; its acceleration and yaw rate at
  ``step`` are the controls last applied (the stored expert's are the ones it is about to apply);
* ``ego_future`` is the *navigation future*: the route ahead of the ego, at the lateral offset it
  has, at the distances the expert's log covers over the next 3 s (so ``command`` follows VAD's
  rule on the route, as it does on the log); it is no ground truth;
* agents the closed loop simulates (reactive mode) have no future yet: their targets continue at
  constant speed along their paths (targets and context only, never an input).
"""

from __future__ import annotations

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import FUTURE_STEPS
from causalvad.world.agents import Tracks
from causalvad.world.config import WorldConfig
from causalvad.world.expert import EgoTrack
from causalvad.world.frames import build_frames
from causalvad.world.simulate import SimulatedScene


def window(tracks: Tracks, start: int, stop: int) -> Tracks:
    """Tracks over sim steps [start, stop), the last step held where the log ends."""
    idx = np.minimum(np.arange(start, stop), tracks.xy.shape[1] - 1)
    return Tracks(tracks.xy[:, idx], tracks.yaw[:, idx], tracks.speed[:, idx], tracks.s[:, idx], tracks.d[:, idx],
                  tracks.size, tracks.labels, tracks.reflectivity, tracks.specs)


def navigation_future(route, ego_xy: np.ndarray, log_s: np.ndarray, step: int, count: int) -> np.ndarray:
    """(count,2) global points: the route ahead of ``ego_xy`` at the lateral offset the ego has,
    at the distances the expert's log covers from ``step`` over the next ``count`` sim steps."""
    s, d = route.project(ego_xy)
    idx = np.minimum(np.arange(step + 1, step + 1 + count), len(log_s) - 1)
    ahead = np.maximum(log_s[idx] - log_s[min(step, len(log_s) - 1)], 0.0)
    return route.pose(float(s) + ahead, float(d))[0]


def render_observation(sim: SimulatedScene, ego: EgoTrack, tracks: Tracks, step: int, cfg: WorldConfig, split: str,
                       name: str, sensor_seed: list, obs_index: int, log_s: np.ndarray, cache: dict | None = None) -> DrivingSample:
    """The DrivingSample at sim ``step``. ``ego`` holds the simulated ego up to ``step`` (arrays of
    at least step+1 entries); ``tracks`` the agents over the whole scene (log or reactive);
    ``log_s`` (T,) the expert's logged route arclength (for the navigation future); ``cache``: a
    dict kept per route (the cameras' road index is built once)."""
    scene = sim.scene
    per = int(round(0.5 / scene.dt))
    hist = int(round(2.0 / scene.dt))
    if step < hist:
        raise ValueError(f"observation at sim step {step}: needs {hist} steps (2 s) of history")
    start, first = (step - hist - per, 1) if step - hist - per >= 0 else (step - hist, 0)
    future = FUTURE_STEPS * per
    stop = step + future + 2
    n = stop - start
    xy = np.zeros((n, 2))
    yaw, speed, accel, yaw_rate = (np.zeros(n) for _ in range(4))
    now = step - start
    xy[: now + 1], yaw[: now + 1] = ego.xy[start: step + 1], ego.yaw[start: step + 1]
    speed[: now + 1], accel[: now + 1], yaw_rate[: now + 1] = ego.speed[start: step + 1], ego.accel[start: step + 1], ego.yaw_rate[start: step + 1]
    xy[now + 1:] = navigation_future(scene.route, ego.xy[step], log_s, step, n - now - 1)
    yaw[now + 1:], speed[now + 1:] = yaw[now], speed[now]
    windowed = SimulatedScene(scene, EgoTrack(xy, yaw, speed, accel, yaw_rate), window(tracks, start, stop))
    cache = {} if cache is None else cache
    if "map_index" in cache:
        windowed._map_index = cache["map_index"]
    seq = np.random.SeedSequence(list(sensor_seed) + [int(obs_index)])
    sample = build_frames(windowed, cfg, split, 0, name, first + 1, cfg.sensors, seq, first_frame=first)[-1]
    if getattr(windowed, "_map_index", None) is not None:
        cache["map_index"] = windowed._map_index
    sample.token = f"{name}-t{step:04d}"
    sample.timestamp = float(step * scene.dt)
    sample.context.update({"frame_index": int(obs_index), "closed_loop": True})
    return sample
