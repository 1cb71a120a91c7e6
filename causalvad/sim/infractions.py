"""What happens on a route, checked at every 10 Hz step, under the route's ``DrivingRules``
(``sim.profile``: ``bench2drive`` by default, ``legacy`` for the rules before profiles).

Every contact of the ego box with an agent's box is typed and judged at fault as NAVSIM does
(``collisions``) and listed in ``contacts``. Which contacts are infractions
(``collision_<pedestrian|vehicle|static>``):

* ``every_contact`` (bench2drive, ``CollisionTest``): any contact while the ego moves at
  >= ``contact_min_speed``, at fault or not, unless it repeats the last counted one: the same
  agent within ``repeat_s`` of it, or any agent while the ego's box centre has not yet left
  ``repeat_m`` around the place of it (CARLA forgets that place once the ego is farther).
* ``at_fault_once`` (legacy): at-fault contacts only, one per agent and route (not CARLA's rule:
  it filters as NAVSIM's non-reactive scoring does, which suits agents replaying logs that cannot
  avoid the ego: a replayed follower rear-ending an ego that runs behind the log is not its
  crash).

Leaving the road (one ``off_road`` infraction per excursion, its start time and place):

* ``lane_centre`` (bench2drive, ``OutsideRouteLanesTest``): the box centre more than
  ``off_road_margin_m`` outside the drivable area; with ``wrong_direction`` also the centre in a
  lane running more than ``wrong_direction_deg`` against the ego's heading (``wrong_direction``
  infraction per excursion; not in the junction box). The route progress made while outside
  still counts towards RC and is summed in ``outside_m``; the score's penalty is multiplied by
  (1 - outside_m / route length) (``driving_score.route_score``).
* ``box_corner`` (legacy): a box corner leaves the drivable area; the progress made meanwhile
  does not count towards RC; no penalty.

Ends (``ended``): ``goal``; ``route_deviation`` (origin more than ``deviation_m`` from the route);
standing below ``blocked_speed``: bench2drive ``vehicle_blocked`` after more than ``blocked_s``
since the last step at or above it (unpenalised), legacy ``scenario_timeout`` after ``blocked_s``
(penalised 0.7); bench2drive's clock, ``route_timeout``, when the time since the hand-over
exceeds ``min_timeout_s`` + progress / (``timeout_speed_share`` x the route's speed limit).
The env ends a route at its ``limit_step`` too (``time_limit`` / ``log_end``).
"""

from __future__ import annotations

import numpy as np

from causalvad.sim.collisions import at_fault, collision_type, contacts, ego_centre, ego_corners, object_kind
from causalvad.sim.controller import EgoState
from causalvad.sim.roadmap import RoadGeometry

# The legacy profile's values, kept importable (highway-env's episodes use them).
DEVIATION_M = 10.0  # m from the route centre line (two lanes and more off it)
BLOCKED_S = 10.0
BLOCKED_SPEED = 0.1  # m/s


class InfractionMonitor:
    def __init__(self, route, road: RoadGeometry):
        self.route = route
        self.rules = route.rules
        self.path = route.sim.scene.route
        self.road = road
        self.infractions: list[dict] = []
        self.contacts: list[dict] = []
        self.hit_agents: set[int] = set()
        self.on_road_progress = 0.0  # RC's numerator (legacy: on-road only; bench2drive: all)
        self.outside_m = 0.0  # progress made outside the route lanes (bench2drive)
        self.s_max = route.start_s
        self.off_road = False
        self.wrong_way = False
        self.blocked_steps = 0
        self.last_moving_t = route.start_step * route.dt
        self.last_hit: dict | None = None  # every_contact: agent, time_s, centre of the last counted
        self.ended: str | None = None

    def _place(self, state: EgoState) -> list:
        return [round(float(state.x), 2), round(float(state.y), 2)]

    def update(self, step: int, state: EgoState, tracks) -> list[dict]:
        """Check the ego at sim ``step`` against ``tracks`` (full-scene arrays) -> new infractions."""
        rules = self.rules
        t = round(step * self.route.dt, 2)
        new = []
        corners = ego_corners(state.xy[None], np.array([state.yaw]))
        areas = self.road.ego_areas(corners, state.xy[None])
        centre = ego_centre(state.xy, state.yaw)
        if rules.off_road == "box_corner":
            off = bool(areas["non_drivable"][0])
        else:
            off = bool(self.road.outside_lanes(centre, rules.off_road_margin_m))
        if off and not self.off_road:
            new.append({"kind": "off_road", "time_s": t, "xy": self._place(state)})
        self.off_road = off
        wrong = bool(rules.wrong_direction and not off and self.road.wrong_direction(centre, state.yaw, rules.wrong_direction_deg))
        if wrong and not self.wrong_way:
            new.append({"kind": "wrong_direction", "time_s": t, "xy": self._place(state)})
        self.wrong_way = wrong
        s, d = self.path.project(state.xy)
        s = float(s)
        if s > self.s_max:
            gained = min(s, self.route.goal_s) - min(self.s_max, self.route.goal_s)
            if rules.off_road == "box_corner":
                self.on_road_progress += 0.0 if off else gained
            else:
                self.on_road_progress += gained
                self.outside_m += gained if (off or wrong) else 0.0
            self.s_max = s
        if len(tracks.labels):
            new += self._collisions(step, t, state, centre, tracks, areas["multiple_lanes"][0] or bool(areas["non_drivable"][0]))
        if abs(float(d)) > rules.deviation_m and self.ended is None:
            new.append({"kind": "route_deviation", "time_s": t, "xy": self._place(state)})
            self.ended = "route_deviation"
        new += self._blocked(step, t, state)
        if rules.time_limit == "bench2drive" and self.ended is None:
            elapsed = t - self.route.start_step * self.route.dt
            progress = max(0.0, self.s_max - self.route.start_s)
            if elapsed > rules.min_timeout_s + progress / (rules.timeout_speed_share * self.route.speed_limit):
                new.append({"kind": "route_timeout", "time_s": t, "xy": self._place(state)})
                self.ended = "route_timeout"
        if self.ended is None and self.s_max >= self.route.goal_s:
            self.ended = "goal"
        self.infractions += new
        return new

    def _collisions(self, step: int, t: float, state: EgoState, centre: np.ndarray, tracks, lanes_or_off: bool) -> list[dict]:
        rules = self.rules
        if self.last_hit is not None and rules.collisions == "every_contact":
            # CARLA forgets the place once the ego is farther than repeat_m, the agent after repeat_s.
            if self.last_hit["place"] is not None and np.linalg.norm(centre - self.last_hit["place"]) > rules.repeat_m:
                self.last_hit["place"] = None
            if self.last_hit["agent"] is not None and t - self.last_hit["time_s"] > rules.repeat_s:
                self.last_hit["agent"] = None
        new = []
        xy, yaw = tracks.xy[:, step:step + 1], tracks.yaw[:, step:step + 1]
        for _, a in contacts(state.xy[None], np.array([state.yaw]), xy, yaw, tracks.size):
            if rules.collisions == "at_fault_once" and a in self.hit_agents:
                continue
            kind = collision_type(state.xy, state.yaw, state.speed, xy[a, 0], yaw[a, 0], tracks.size[a],
                                  tracks.speed[a, step], tracks.labels[a])
            fault = at_fault(kind, lanes_or_off)
            obj = object_kind(tracks.labels[a])
            record = {"time_s": t, "xy": self._place(state), "agent": int(a), "object": obj, "type": kind,
                      "role": tracks.specs[a].role, "at_fault": fault}
            if rules.collisions == "at_fault_once":
                counted = fault
                if fault:
                    self.hit_agents.add(a)
            else:
                repeat = self.last_hit is not None and (self.last_hit["agent"] == a or self.last_hit["place"] is not None)
                counted = state.speed >= rules.contact_min_speed and not repeat
                if counted:
                    self.last_hit = {"agent": int(a), "time_s": t, "place": centre.copy()}
            self.contacts.append(record if rules.collisions == "at_fault_once" else {**record, "counted": bool(counted)})
            if counted:
                new.append({"kind": f"collision_{obj}", **record})
        return new

    def _blocked(self, step: int, t: float, state: EgoState) -> list[dict]:
        rules = self.rules
        if self.ended is not None:
            return []
        if rules.blocked_penalised:  # legacy: blocked_s of consecutive slow steps
            self.blocked_steps = self.blocked_steps + 1 if state.speed < rules.blocked_speed else 0
            if self.blocked_steps * self.route.dt >= rules.blocked_s:
                self.ended = "scenario_timeout"
                return [{"kind": "scenario_timeout", "time_s": t, "xy": self._place(state)}]
            return []
        if state.speed >= rules.blocked_speed:
            self.last_moving_t = t
        elif t - self.last_moving_t > rules.blocked_s + 1e-9:
            self.ended = "vehicle_blocked"
            return [{"kind": "vehicle_blocked", "time_s": t, "xy": self._place(state)}]
        return []

    @property
    def route_completion(self) -> float:
        return float(np.clip(self.on_road_progress / max(self.route.length_m, 1e-6), 0.0, 1.0))

    @property
    def outside_share(self) -> float:
        """Share of the route's length progressed outside the route lanes (bench2drive; 0 legacy)."""
        return float(np.clip(self.outside_m / max(self.route.length_m, 1e-6), 0.0, 1.0))
