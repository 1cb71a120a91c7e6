"""Reactive agents: the world's IDM, stepped one 10 Hz step at a time with the simulated ego as
a leader of its lane group (as ``world.simulate.run_scene`` makes the ego the leader of its
followers, here for every agent of the ego's group: followers, the lead, cut-in cars, lane
changers of the ego's road, the zone's objects).

The update is ``world.agents.simulate_agents``' explicit-Euler IDM step, restated for one step
so that the ego's state can change between steps (``tests/test_sim_reactive.py`` checks that,
with the expert's log as the ego, it reproduces the logged followers). Agents of other groups
(oncoming and crossing traffic, pedestrians, parked cars) keep their logged tracks: in the
world they never react to the ego.
"""

from __future__ import annotations

import numpy as np

from causalvad.world.agents import IDM_B, IDM_S0, IDM_T, Tracks
from causalvad.world.expert import EGO_LENGTH, EGO_WIDTH

EGO_GROUP = "ego"
FUTURE_FILL = 40  # sim steps of constant-speed continuation kept ahead (the sensors read 31)


class ReactiveAgents:
    """The ego group's agents of ``log`` (full-scene Tracks), advanced from ``start`` on."""

    def __init__(self, log: Tracks, start: int, dt: float):
        specs = log.specs
        self.rows = np.array([i for i, sp in enumerate(specs) if sp.group == EGO_GROUP and sp.path is not None], dtype=np.int64)
        self.dt = dt
        self.tracks = Tracks(log.xy.copy(), log.yaw.copy(), log.speed.copy(), log.s.copy(), log.d.copy(), log.size, log.labels,
                             log.reflectivity, specs)
        self.step = start
        n, steps = len(self.rows), log.xy.shape[1]
        self.steps = steps
        if n == 0:
            return
        sub = [specs[i] for i in self.rows]
        size = log.size[self.rows]
        self.width, self.length = size[:, 0], size[:, 1]
        self.idm = np.array([sp.idm for sp in sub])
        self.a_max = np.array([sp.a_max for sp in sub])
        self.b_max = np.array([sp.b_max for sp in sub])
        self.v_des = np.stack([sp.v_des if sp.v_des is not None else np.full(steps, sp.v0) for sp in sub])
        self.d_prof = np.stack([sp.d_profile if sp.d_profile is not None else np.full(steps, sp.d0) for sp in sub])
        self.lat_thr = (self.width[:, None] + np.concatenate([self.width, [EGO_WIDTH]])[None, :]) / 2 + 0.3
        self.half_len = (self.length[:, None] + np.concatenate([self.length, [EGO_LENGTH + 1.0]])[None, :]) / 2
        self.sqrt_ab = np.sqrt(np.maximum(self.a_max, 0.1) * IDM_B)
        self.look = int(round(1.5 / dt))
        self.paths = [sp.path for sp in sub]
        self.slips = [np.gradient(sp.d_profile, dt) if sp.d_profile is not None else None for sp in sub]
        self.yaw_offset = np.array([sp.yaw_offset for sp in sub])
        self.s = log.s[self.rows, start].copy()
        self.v = log.speed[self.rows, start].copy()

    def advance(self, ego_s: float, ego_d: float, ego_v: float) -> None:
        """One step: the ego at (s, d) on its route with speed v (at the current step) may lead."""
        k = self.step
        if len(self.rows) == 0 or k + 1 >= self.steps:
            self.step += 1
            return
        n = len(self.rows)
        sk, vk, dk = self.s, self.v, self.d_prof[:, k]
        dk_ahead = self.d_prof[:, min(k + self.look, self.steps - 1)]
        all_s = np.concatenate([sk, [ego_s]])
        all_v = np.concatenate([vk, [ego_v]])
        all_d = np.concatenate([dk, [ego_d]])
        ds = all_s[None, :] - sk[:, None]
        lateral = np.minimum(np.abs(all_d[None, :] - dk[:, None]), np.abs(all_d[None, :] - dk_ahead[:, None]))
        same = np.ones((n, n + 1), bool)
        same[np.arange(n), np.arange(n)] = False
        is_leader = same & (ds > 0) & (lateral < self.lat_thr)
        gap = np.where(is_leader, ds - self.half_len, np.inf)
        lead = np.argmin(gap, axis=1)
        gap_min = gap[np.arange(n), lead]
        dv = vk - all_v[lead]
        v0 = np.maximum(self.v_des[:, k], 1e-3)
        free = 1.0 - (vk / v0) ** 4
        s_star = IDM_S0 + np.maximum(0.0, vk * IDM_T + vk * dv / (2 * self.sqrt_ab))
        interaction = np.where(np.isfinite(gap_min), (s_star / np.maximum(gap_min, 0.1)) ** 2, 0.0)
        acc_idm = self.a_max * (free - interaction)
        acc_track = (self.v_des[:, k] - vk) / 0.5
        acc = np.clip(np.where(self.idm, acc_idm, acc_track), -self.b_max, self.a_max)
        v_next = np.maximum(vk + acc * self.dt, 0.0)
        self.s = sk + 0.5 * (vk + v_next) * self.dt
        self.v = v_next
        self.step = k + 1
        self._write(k + 1)

    def _write(self, k: int) -> None:
        t = self.tracks
        for j, row in enumerate(self.rows):
            xy, path_yaw = self.paths[j].pose(self.s[j], self.d_prof[j, k])
            slip = np.arctan2(self.slips[j][k], max(self.v[j], 1.0)) if self.slips[j] is not None else 0.0
            t.xy[row, k], t.yaw[row, k] = xy, path_yaw + slip + self.yaw_offset[j]
            t.speed[row, k], t.s[row, k], t.d[row, k] = self.v[j], self.s[j], self.d_prof[j, k]
        # Past the current step the simulated agents have no track yet: continue at constant
        # speed along their paths (sensor targets only; see observe.py).
        end = min(self.steps, k + 1 + FUTURE_FILL)
        if k + 1 < end:
            for j, row in enumerate(self.rows):
                ahead = self.s[j] + self.v[j] * self.dt * np.arange(1, end - k)
                xy, path_yaw = self.paths[j].pose(ahead, self.d_prof[j, k + 1:end])
                t.xy[row, k + 1:end], t.yaw[row, k + 1:end] = xy, path_yaw + self.yaw_offset[j]
                t.speed[row, k + 1:end], t.s[row, k + 1:end] = self.v[j], ahead
