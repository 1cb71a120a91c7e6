"""Tracking a 6-step plan on the world's kinematic bicycle: pure pursuit + a PI-like speed loop.

NAVSIM tracks plans with an LQR; we use the two controllers the world's expert already rests on
(documented choice): steering by pure pursuit on the plan's polyline (look-ahead
``clip(0.4 v + 2, 2, 10)`` m, shorter than the expert's own ``clip(0.6 v + 3, 3, 12)``: a plan is
often already the path of a pure-pursuit follower that cut its corners, and pursuing it with
the same look-ahead cut them a second time, which put the closed-loop expert 0.5 m deeper into
right turns than its log, into the traffic turning beside it), acceleration by feed-forward of the plan's speed
profile plus feedback on speed and on the along-path position error:

    a = dv_ref/dt + K_V (v_ref(t) - v) + K_S (s_ref(t) - s_ego),   clipped to [-A_BRAKE, A_ACCEL]

where s_ref(t) is the plan's arclength at time t (piecewise linear through the origin at t=0 and
the six points at 0.5 ... 3.0 s, extended past 3 s at the last segment's speed), s_ego the ego's
projection on that polyline. The bicycle integrates exactly as ``world.expert.simulate_expert``
does (midpoint rule, wheelbase 2.7 m, steering +-0.6 rad, no reversing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.geometry import FUTURE_STEPS, STEP_S
from causalvad.world.expert import MAX_STEER, WHEELBASE

K_V = 1.2  # 1/s
K_S = 0.6  # 1/s^2
A_ACCEL = 3.0  # m/s^2, the most the controller accelerates
A_BRAKE = 8.0  # m/s^2, the most it brakes (the expert never exceeds 7)
LOOK_GAIN, LOOK_BASE, LOOK_MIN, LOOK_MAX = 0.4, 2.0, 2.0, 10.0  # pure-pursuit look-ahead, s and m (see the module doc)


@dataclass
class EgoState:
    """x, y (m, global), yaw (rad), speed (m/s), accel (m/s^2, last applied), yaw_rate (rad/s,
    last applied)."""

    x: float
    y: float
    yaw: float
    speed: float
    accel: float = 0.0
    yaw_rate: float = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


def bicycle_step(state: EgoState, accel: float, steer: float, dt: float) -> EgoState:
    """One ``dt`` step of the world's kinematic bicycle (``simulate_expert``'s integration)."""
    steer = float(np.clip(steer, -MAX_STEER, MAX_STEER))
    v = state.speed
    omega = v / WHEELBASE * np.tan(steer)
    v_next = max(0.0, v + accel * dt)
    v_mid = 0.5 * (v + v_next)
    yaw_mid = state.yaw + 0.5 * omega * dt
    return EgoState(state.x + v_mid * dt * np.cos(yaw_mid), state.y + v_mid * dt * np.sin(yaw_mid),
                    state.yaw + omega * dt, v_next, (v_next - v) / dt, float(omega))


def plan_to_global(plan: np.ndarray, state: EgoState) -> np.ndarray:
    """plan (6,2) ego frame (x right, y forward, m) -> (6,2) global."""
    plan = np.asarray(plan, float)
    fwd = np.array([np.cos(state.yaw), np.sin(state.yaw)])
    right = np.array([np.sin(state.yaw), -np.cos(state.yaw)])
    return state.xy + plan[:, 0:1] * right + plan[:, 1:2] * fwd


def check_plan(plan, where: str = "plan") -> np.ndarray:
    plan = np.asarray(plan, dtype=np.float64)
    if plan.shape != (FUTURE_STEPS, 2):
        raise ValueError(f"{where}: shape {plan.shape}, expected ({FUTURE_STEPS}, 2) ego-frame positions (m) at 0.5 ... 3.0 s")
    if not np.all(np.isfinite(plan)):
        raise ValueError(f"{where}: holds NaN or inf")
    return plan


class PlanTracker:
    """Tracks one plan, given in the ego frame of ``state`` at the time it was made."""

    def __init__(self, plan: np.ndarray, state: EgoState):
        pts = np.concatenate([state.xy[None], plan_to_global(check_plan(plan), state)])  # (7,2)
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        self.times = STEP_S * np.arange(FUTURE_STEPS + 1)
        self.s_knots = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.seg_speed = seg_len / STEP_S
        # Geometry for projection and look-ahead: drop near-repeated points (a stopping plan).
        keep = np.concatenate([[True], seg_len > 1e-3])
        self.path = pts[keep]
        self.path_s = self.s_knots[keep]
        last = seg[seg_len > 1e-3][-1] if (seg_len > 1e-3).any() else np.array([np.cos(state.yaw), np.sin(state.yaw)])
        self.end_dir = last / max(np.linalg.norm(last), 1e-9)

    def s_ref(self, t: float) -> float:
        if t <= self.times[-1]:
            return float(np.interp(t, self.times, self.s_knots))
        return float(self.s_knots[-1] + self.seg_speed[-1] * (t - self.times[-1]))

    def v_ref(self, t: float) -> float:
        """The plan's speed at ``t``: each segment's mean speed held at its middle (0.25, 0.75,
        ... 2.75 s), linear between, the first slope extended back to t=0, the last speed kept
        after 2.75 s. A segment's mean held over the whole segment would lag the plan by a
        quarter step and hide its acceleration from the feed-forward."""
        mid = self.times[:-1] + STEP_S / 2
        if t <= mid[0]:
            slope = (self.seg_speed[1] - self.seg_speed[0]) / STEP_S
            return float(max(0.0, self.seg_speed[0] + slope * (t - mid[0])))
        return float(np.interp(t, mid, self.seg_speed))

    def point_at(self, s: float) -> np.ndarray:
        if len(self.path) < 2 or s >= self.path_s[-1]:
            return self.path[-1] + self.end_dir * (s - self.path_s[-1])
        return np.stack([np.interp(s, self.path_s, self.path[:, 0]), np.interp(s, self.path_s, self.path[:, 1])])

    def project(self, xy: np.ndarray) -> float:
        """Arclength of the point of the plan polyline (extended past its end) nearest ``xy``."""
        if len(self.path) < 2:
            return float(max(0.0, (xy - self.path[-1]) @ self.end_dir))
        a, b = self.path[:-1], self.path[1:]
        ab = b - a
        u = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(a + u[:, None] * ab - xy, axis=1)
        beyond = (xy - self.path[-1]) @ self.end_dir
        i = int(np.argmin(d))
        s = self.path_s[i] + u[i] * (self.path_s[i + 1] - self.path_s[i])
        if beyond > 0 and u[-1] >= 1.0 and i == len(d) - 1:
            s = self.path_s[-1] + beyond
        return float(s)

    def control(self, state: EgoState, t: float, dt: float) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad) at ``t`` s after the plan was made."""
        s_ego = self.project(state.xy)
        v_ref = self.v_ref(t)
        dv_ff = (self.v_ref(t + dt) - v_ref) / dt
        accel = dv_ff + K_V * (v_ref - state.speed) + K_S * (self.s_ref(t) - s_ego)
        if v_ref < 0.05 and self.s_ref(t + 1.0) - s_ego < 0.2 and state.speed < 0.5:
            accel = min(accel, -state.speed / dt)  # the plan stands here: come to a full stop, not a creep
        accel = float(np.clip(accel, -A_BRAKE, A_ACCEL))
        if self.path_s[-1] < 0.5 and s_ego < 0.5:
            return accel, 0.0  # a plan that stays put: nothing to steer towards
        look = float(np.clip(LOOK_GAIN * state.speed + LOOK_BASE, LOOK_MIN, LOOK_MAX))
        target = self.point_at(s_ego + look)
        alpha = np.arctan2(target[1] - state.y, target[0] - state.x) - state.yaw
        steer = float(np.arctan2(2 * WHEELBASE * np.sin(alpha), look))
        return accel, float(np.clip(steer, -MAX_STEER, MAX_STEER))


def track(plan: np.ndarray, state: EgoState, steps: int, dt: float) -> list[EgoState]:
    """Open-loop tracking of one plan for ``steps`` steps -> the steps+1 states (NAVSIM's 4 s
    rollout: steps=40, dt=0.1; past 3 s the plan continues at its last segment's speed)."""
    tracker = PlanTracker(plan, state)
    states = [state]
    for k in range(steps):
        accel, steer = tracker.control(states[-1], k * dt, dt)
        states.append(bicycle_step(states[-1], accel, steer, dt))
    return states
