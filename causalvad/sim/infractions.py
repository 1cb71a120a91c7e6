"""What happens on a route, checked at every 10 Hz step: collisions, off-road, deviation, blocking.

* collision: the ego box touches an agent's box; typed and judged at fault as NAVSIM does
  (``collisions``); an at-fault contact is an infraction ``collision_<pedestrian|vehicle|static>``,
  counted once per agent (CARLA counts one per actor); contacts not at fault (rear-ended, hit
  standing) are listed in ``contacts`` only.
* off_road: a box corner leaves the drivable area; one infraction per excursion (its start
  time and place); the progress made meanwhile does not count towards route completion.
* route_deviation: the ego origin is more than ``DEVIATION_M`` from the route: the route ends.
* scenario_timeout: the ego stands (speed < ``BLOCKED_SPEED``) for ``BLOCKED_S`` s: the route ends.
"""

from __future__ import annotations

import numpy as np

from causalvad.sim.collisions import at_fault, collision_type, contacts, ego_corners, object_kind
from causalvad.sim.controller import EgoState
from causalvad.sim.roadmap import RoadGeometry

DEVIATION_M = 10.0  # m from the route centre line (two lanes and more off it)
BLOCKED_S = 10.0
BLOCKED_SPEED = 0.1  # m/s


class InfractionMonitor:
    def __init__(self, route, road: RoadGeometry):
        self.route = route
        self.path = route.sim.scene.route
        self.road = road
        self.infractions: list[dict] = []
        self.contacts: list[dict] = []
        self.hit_agents: set[int] = set()
        self.on_road_progress = 0.0
        self.s_max = route.start_s
        self.off_road = False
        self.blocked_steps = 0
        self.ended: str | None = None

    def _place(self, state: EgoState) -> list:
        return [round(float(state.x), 2), round(float(state.y), 2)]

    def update(self, step: int, state: EgoState, tracks) -> list[dict]:
        """Check the ego at sim ``step`` against ``tracks`` (full-scene arrays) -> new infractions."""
        t = round(step * self.route.dt, 2)
        new = []
        corners = ego_corners(state.xy[None], np.array([state.yaw]))
        areas = self.road.ego_areas(corners, state.xy[None])
        off = bool(areas["non_drivable"][0])
        if off and not self.off_road:
            new.append({"kind": "off_road", "time_s": t, "xy": self._place(state)})
        self.off_road = off
        s, d = self.path.project(state.xy)
        s = float(s)
        if s > self.s_max:
            if not off:
                self.on_road_progress += min(s, self.route.goal_s) - min(self.s_max, self.route.goal_s)
            self.s_max = s
        if len(tracks.labels):
            xy, yaw = tracks.xy[:, step:step + 1], tracks.yaw[:, step:step + 1]
            for _, a in contacts(state.xy[None], np.array([state.yaw]), xy, yaw, tracks.size):
                if a in self.hit_agents:
                    continue
                kind = collision_type(state.xy, state.yaw, state.speed, xy[a, 0], yaw[a, 0], tracks.size[a],
                                      tracks.speed[a, step], tracks.labels[a])
                fault = at_fault(kind, areas["multiple_lanes"][0] or off)
                obj = object_kind(tracks.labels[a])
                record = {"time_s": t, "xy": self._place(state), "agent": int(a), "object": obj, "type": kind,
                          "role": tracks.specs[a].role, "at_fault": fault}
                self.contacts.append(record)
                if fault:
                    self.hit_agents.add(a)
                    new.append({"kind": f"collision_{obj}", **record})
        if abs(float(d)) > DEVIATION_M and self.ended is None:
            new.append({"kind": "route_deviation", "time_s": t, "xy": self._place(state)})
            self.ended = "route_deviation"
        self.blocked_steps = self.blocked_steps + 1 if state.speed < BLOCKED_SPEED else 0
        if self.blocked_steps * self.route.dt >= BLOCKED_S and self.ended is None:
            new.append({"kind": "scenario_timeout", "time_s": t, "xy": self._place(state)})
            self.ended = "scenario_timeout"
        if self.ended is None and self.s_max >= self.route.goal_s:
            self.ended = "goal"
        self.infractions += new
        return new

    @property
    def route_completion(self) -> float:
        return float(np.clip(self.on_road_progress / max(self.route.length_m, 1e-6), 0.0, 1.0))
