"""The expert ego: a kinematic bicycle following its route, with a causal speed policy.

Simulated at ``1/dt`` Hz (10 Hz by default), sampled at 2 Hz by the frame builder.

Steering: pure pursuit on the route (look-ahead 3..12 m growing with speed), wheelbase 2.7 m,
steering clipped to +-0.6 rad. Speed: the Intelligent Driver Model against

* a free speed: the cruise speed, capped by road curvature (lateral acceleration <= 2.5 m/s^2
  anywhere in the next 60 m, reachable braking at 1.5 m/s^2) and by traffic cones within 3 m
  of the route (construction speed 4 m/s, reached 5 m before the first cone);
* obstacles: every agent whose footprint is inside the ego's corridor (ego half width + the
  agent's half extent across the route + 0.6 m) ahead of the ego now, or will be within the
  next 2 s. An agent already in the corridor is followed at its speed along the route; one
  about to enter (crossing traffic, a pedestrian stepping out, a cut-in) is followed at its
  speed along the route at entry (about 0 for crossing traffic and pedestrians: the ego yields).

So the expert brakes because of a lead car, a pedestrian, crossing traffic, a cut-in, a bend
or cones, never because of an intersection or a crosswalk as such.

The ego box (VAD): 4.084 m x 1.85 m, centred 0.5 m ahead of the ego origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.world.agents import Tracks
from causalvad.world.paths import Path

EGO_LENGTH = 4.084
EGO_WIDTH = 1.85
EGO_CENTRE_AHEAD = 0.5
EGO_FRONT = EGO_CENTRE_AHEAD + EGO_LENGTH / 2
WHEELBASE = 2.7
MAX_STEER = 0.6
A_MAX = 1.5  # m/s^2
B_HARD = 7.0  # m/s^2, the most the expert ever brakes
IDM_B = 2.0
IDM_S0 = 2.5
IDM_T = 1.2
A_LAT = 2.5  # m/s^2, comfortable lateral acceleration in bends
B_PLAN = 1.5  # m/s^2, anticipatory braking for bends and cones
CONE_RADIUS = 3.0  # m, lateral distance of a cone to the route that makes the expert slow down
CONE_SPEED = 4.0  # m/s
CORRIDOR_MARGIN = 0.6
HORIZON_S = 2.0


@dataclass
class EgoTrack:
    """The expert over T sim steps: xy (T,2) m, yaw (T,) rad, speed (T,) m/s,
    accel (T,) m/s^2 (longitudinal), yaw_rate (T,) rad/s."""

    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray


def _corridor_view(route: Path, tracks: Tracks):
    """Agents seen from the route: s of their far edge's near side, speed along the route,
    and whether they are inside the ego corridor; each (A,T)."""
    s, d = route.project(tracks.xy)
    rel = tracks.yaw - np.interp(np.clip(s, 0, route.length), route.s, route.heading)
    w, l = tracks.size[:, 0:1], tracks.size[:, 1:2]
    across = np.abs(np.sin(rel)) * l / 2 + np.abs(np.cos(rel)) * w / 2
    along = np.abs(np.cos(rel)) * l / 2 + np.abs(np.sin(rel)) * w / 2
    inside = np.abs(d) < EGO_WIDTH / 2 + across + CORRIDOR_MARGIN
    v_along = tracks.speed * np.cos(rel)
    return s - along, v_along, inside


def simulate_expert(route: Path, tracks: Tracks, steps: int, dt: float, cruise: float, v0: float,
                    s0: float = 0.0, cones_xy: np.ndarray | None = None, replay: EgoTrack | None = None,
                    replay_steps: int = 0) -> EgoTrack:
    """Drive the route from arclength ``s0`` at speed ``v0`` for ``steps`` steps of ``dt`` s.

    With ``replay`` (an EgoTrack of at least ``replay_steps + 1`` steps), the first
    ``replay_steps`` steps are copied from it, state and controls (so speed, acceleration and
    yaw rate at those steps are exactly the replayed ones), and the state it reaches at step
    ``replay_steps``; the expert decides from that step on. Paired interventions use it to give
    both arms one past (``causalvad.world.pairs``).
    """
    near_s, v_along, inside = _corridor_view(route, tracks) if len(tracks.labels) else (None, None, None)
    horizon = int(round(HORIZON_S / dt))
    if cones_xy is not None and len(cones_xy):
        cone_s, cone_d = route.project(cones_xy)
        cone_s = cone_s[np.abs(cone_d) < CONE_RADIUS]
    else:
        cone_s = np.zeros(0)
    look_s = np.arange(0.0, 60.0, 1.0)
    xy = np.zeros((steps, 2))
    yaw = np.zeros(steps)
    speed = np.zeros(steps)
    accel = np.zeros(steps)
    yaw_rate = np.zeros(steps)
    p, h = route.pose(s0)
    xy[0], yaw[0], speed[0] = p, h, v0
    start = 0
    if replay is not None and replay_steps > 0:
        if not 0 < replay_steps < min(steps, len(replay.speed)):
            raise ValueError(f"simulate_expert: replay_steps={replay_steps} must be in 1..{min(steps, len(replay.speed)) - 1} "
                             f"(scene of {steps} steps, replay of {len(replay.speed)})")
        n = replay_steps
        xy[:n + 1], yaw[:n + 1], speed[:n + 1] = replay.xy[:n + 1], replay.yaw[:n + 1], replay.speed[:n + 1]
        accel[:n], yaw_rate[:n] = replay.accel[:n], replay.yaw_rate[:n]
        start = n
    sqrt_ab = np.sqrt(A_MAX * IDM_B)
    for k in range(start, steps):
        v = speed[k]
        s_e = float(route.project(xy[k])[0])
        # Free speed: cruise, bends ahead, cones ahead.
        kappa = np.abs(route.curvature_at(s_e + look_s))
        v_bend = np.sqrt(A_LAT / np.maximum(kappa, 1e-4))
        v_free = min(cruise, float(np.min(np.sqrt(v_bend ** 2 + 2 * B_PLAN * look_s))))
        ahead = cone_s - s_e
        ahead = ahead[(ahead > -5.0) & (ahead < 40.0)]
        if len(ahead):
            v_free = min(v_free, float(np.sqrt(CONE_SPEED ** 2 + 2 * B_PLAN * max(0.0, ahead.min() - 5.0))))
        v_free = max(v_free, 0.5)
        acc = A_MAX * (1.0 - (v / v_free) ** 4)
        if near_s is not None:
            window = slice(k, min(k + horizon + 1, steps))
            gaps = near_s[:, window] - (s_e + EGO_FRONT)
            occupied = inside[:, window] & (gaps > -1.0)
            has = occupied.any(axis=1)
            if has.any():
                first = np.argmax(occupied, axis=1)
                rows = np.flatnonzero(has)
                gap = np.maximum(gaps[rows, first[rows]], 0.05)
                v_obs = np.maximum(v_along[rows, window.start + first[rows]], 0.0)
                s_star = IDM_S0 + np.maximum(0.0, v * IDM_T + v * (v - v_obs) / (2 * sqrt_ab))
                acc = acc - A_MAX * float(np.max((s_star / gap) ** 2))
        acc = float(np.clip(acc, -B_HARD, A_MAX))
        # Pure pursuit on the route.
        look = float(np.clip(0.6 * v + 3.0, 3.0, 12.0))
        target, _ = route.pose(s_e + look)
        alpha = np.arctan2(target[1] - xy[k, 1], target[0] - xy[k, 0]) - yaw[k]
        steer = float(np.clip(np.arctan2(2 * WHEELBASE * np.sin(alpha), look), -MAX_STEER, MAX_STEER))
        omega = v / WHEELBASE * np.tan(steer)
        accel[k], yaw_rate[k] = acc, omega
        if k + 1 < steps:
            v_next = max(0.0, v + acc * dt)
            accel[k] = (v_next - v) / dt
            v_mid = 0.5 * (v + v_next)
            yaw_mid = yaw[k] + 0.5 * omega * dt
            xy[k + 1] = xy[k] + v_mid * dt * np.array([np.cos(yaw_mid), np.sin(yaw_mid)])
            yaw[k + 1] = yaw[k] + omega * dt
            speed[k + 1] = v_next
    return EgoTrack(xy, yaw, speed, accel, yaw_rate)
