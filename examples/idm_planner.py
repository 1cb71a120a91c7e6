"""A rule-based planner written outside causalvad: it imports numpy and nothing else.

It reads the observation the registered env hands a planner each step (docs/external_planners.md):
  ego_status (5,)   vx, vy (m/s, ego frame: x right, y forward), ax, ay (m/s^2), yaw rate (rad/s)
  command           0 right, 1 left, 2 straight
  raster (3, H, W)  the BEV raster over x in [-15, 15] m (columns) and y in [-30, 30] m (rows);
                    channel 0 is occupancy: 1 in an object's footprint now, 0.5 where it was 0.5 s ago
and returns a plan (6, 2): ego-frame positions (m) at 0.5, 1.0, ..., 3.0 s.

The rule: the Intelligent Driver Model along the current heading. The leader is the nearest
occupied cell ahead in a corridor as wide as the ego car; its speed is read from the
motion trail behind it (0.5 cells: where it was 0.5 s ago). The plan bends with the ego's
current yaw rate, so it keeps a curve it is already in and goes straight otherwise.
"""

from __future__ import annotations

import numpy as np

X_RANGE, Y_RANGE = (-15.0, 15.0), (-30.0, 30.0)  # m: the raster's extent (the sample contract's)
STEPS, DT = 6, 0.5  # the plan: 6 positions 0.5 s apart


class IDMPlanner:
    """``plan(observation) -> (6, 2)``. IDM parameters in SI units (m, s, m/s, m/s^2)."""

    def __init__(self, desired_speed=10.0, time_gap=1.5, min_gap=3.0, max_accel=1.5, comfort_decel=2.5,
                 corridor_half_width=1.2, ego_front=2.5):
        self.v0, self.T, self.s0 = desired_speed, time_gap, min_gap
        self.a, self.b = max_accel, comfort_decel
        self.half_width, self.front = corridor_half_width, ego_front

    def leader(self, raster: np.ndarray) -> tuple[float, float] | None:
        """(gap m, speed m/s) of the nearest object ahead in the ego's corridor, or None."""
        occupancy = np.asarray(raster[0], dtype=np.float64)
        rows, cols = occupancy.shape
        x = X_RANGE[0] + (np.arange(cols) + 0.5) * (X_RANGE[1] - X_RANGE[0]) / cols
        y = Y_RANGE[0] + (np.arange(rows) + 0.5) * (Y_RANGE[1] - Y_RANGE[0]) / rows
        corridor = occupancy[:, np.abs(x) <= self.half_width]
        ahead = y > self.front
        now = ahead & (corridor >= 0.99).any(axis=1)
        if not now.any():
            return None
        first = int(np.flatnonzero(now)[0])
        trail = 0  # rows of "was here 0.5 s ago" just behind the footprint: how far it moved
        while first - trail - 1 >= 0 and ahead[first - trail - 1] and (np.abs(corridor[first - trail - 1] - 0.5) < 0.1).any():
            trail += 1
        cell = (Y_RANGE[1] - Y_RANGE[0]) / rows
        return float(y[first] - self.front), trail * cell / DT

    def accel(self, speed: float, lead: tuple[float, float] | None) -> float:
        free = 1.0 - (speed / self.v0) ** 4
        if lead is None:
            return self.a * free
        gap, lead_speed = max(lead[0], 0.1), lead[1]
        wanted = self.s0 + max(0.0, speed * self.T + speed * (speed - lead_speed) / (2.0 * np.sqrt(self.a * self.b)))
        return self.a * (free - (wanted / gap) ** 2)

    def plan(self, observation: dict) -> np.ndarray:
        status = np.asarray(observation["ego_status"], dtype=np.float64)
        speed, yaw_rate = float(np.hypot(status[0], status[1])), float(status[4])
        lead = self.leader(observation["raster"]) if "raster" in observation else None
        out, s, v, heading = np.zeros((STEPS, 2)), 0.0, speed, 0.0
        sub = 5  # integrate the IDM 5 times per plan step
        for t in range(STEPS):
            for _ in range(sub):
                dt = DT / sub
                gap = None if lead is None else (lead[0] + lead[1] * (t * DT) - s, lead[1])
                v = max(0.0, v + self.accel(v, gap) * dt)
                s += v * dt
                heading += yaw_rate * dt
                out[t] += v * dt * np.array([-np.sin(heading), np.cos(heading)])  # heading 0 is +y (forward)
            if t + 1 < STEPS:
                out[t + 1] = out[t]
        return out

    __call__ = plan
