"""One highway-env episode driven closed loop: plan at 2 Hz, 10 Hz steps, infractions checked at each.

    ep = HighwayEpisode("intersection-v1", world_cfg)
    sample = ep.reset(seed=0)                 # DrivingSample (observe.py)
    while not ep.ended:
        sample = ep.step(planner(sample))     # plan (6,2) ego frame, m; None for the expert ego
    ep.record()                               # the episode's DRIVE.json record

Each ``step`` sets the plan on the ego (``vehicle.PlannedVehicle``) and runs highway-env's own
``env.step`` ``10 / replan_hz`` times (0.1 s each). Checked after every 0.1 s step, as the world's
``sim.infractions`` does:

* collision: highway-env's own check set the ego's ``crashed`` (it also ends the episode there);
  the object hit is the nearest other one it marked crashed. Every ego collision is an infraction
  ``collision_vehicle`` (``collision_static`` for an ``Obstacle``): CARLA / Bench2Drive penalise
  every collision, and highway-env ends the episode on any; nuPlan's collision type and at-fault
  judgement (``sim.collisions``) are recorded beside it for reading.
* off_road: a corner of the ego box lies on no lane of the network (``AbstractLane.on_lane``,
  with ``OFF_ROAD_MARGIN_M``);
  one infraction per excursion; progress made meanwhile does not count towards RC.
* route_deviation: the ego origin is more than ``DEVIATION_M`` (10 m) off the route: it ends.
* scenario_timeout: standing (< 0.1 m/s) for ``BLOCKED_S`` (10 s): it ends.
* goal: the ego's own progress along its route reaches the route's goal (``scenarios``);
  env_terminated: highway-env ended the episode short of that goal (its ``has_arrived`` reads
  the nearest lane, whichever road the car is on, and some environments end off-road): no
  arrival; time_limit: the env's duration.
Route completion = on-road progress along the route / its length; ``sim.driving_score`` turns it
and the infractions into DS, penalty and success.
"""

from __future__ import annotations

import numpy as np

from causalvad.sim.collisions import at_fault, collision_type, ego_corners
from causalvad.sim.controller import EgoState, check_plan, plan_to_global
from causalvad.sim.driving_score import route_score
from causalvad.sim.highway.frames import ego_origin, global_to_hw, hw_to_global
from causalvad.sim.highway.observe import HighwayObserver
from causalvad.sim.highway.scenarios import SIM_HZ, build_route, make_env, reset_env, scenario, time_limit_s
from causalvad.sim.highway.vehicle import install_expert_ego, install_planned_ego
from causalvad.sim.infractions import BLOCKED_S, BLOCKED_SPEED, DEVIATION_M
from causalvad.world.agents import CLASS, SIZES

PLAN_LIMIT = 100.0  # m, as DrivingEnv clips a plan
# highway-env's lanes do not tile its roads exactly (its roundabout's entries meet the ring with
# gaps of up to 0.6 m its own IDM cars cut across): a corner counts as off-road once it is
# more than this outside every lane.
OFF_ROAD_MARGIN_M = 0.75
# highway-env ends the intersection at its own goal with the box centre, 0.5 m ahead of our
# origin: so near our goal, its end is the arrival.
GOAL_TOLERANCE_M = 1.0


def maneuver_of(route) -> str:
    """left / right / straight from the route's heading change between start and goal (> 45 deg)."""
    yaw = route.path.pose(np.array([route.start_s, route.goal_s]))[1]
    turn = float(np.degrees(np.angle(np.exp(1j * (yaw[1] - yaw[0])))))
    return "left" if turn > 45 else "right" if turn < -45 else "straight"


class HighwayEpisode:
    def __init__(self, env_id: str, cfg, expert: bool = False, replan_hz: float = 2.0, weather: float = 0.0):
        per = SIM_HZ / float(replan_hz)
        if replan_hz <= 0 or abs(per - round(per)) > 1e-9:
            raise ValueError(f"--replan-hz {replan_hz}: must divide highway-env's {SIM_HZ} Hz here (e.g. 2, 5, 10)")
        self.env_id, self.cfg, self.expert, self.weather = env_id, cfg, bool(expert), float(weather)
        self.sc = scenario(env_id)
        self.env = make_env(env_id)
        self.steps_per_replan = int(round(per))
        self.dt = 1.0 / SIM_HZ
        self.ended: str | None = None

    # -- episode ------------------------------------------------------------------------------

    def reset(self, seed: int, index: int = 0, ego_speed: float | None = None):
        """Reset highway-env with ``seed`` (``ego_speed``: start the ego at this speed, m/s, instead
        of the env's; scripted tests use 0) -> the first observation."""
        env = reset_env(self.env, seed)
        if ego_speed is not None:
            env.vehicle.speed = float(ego_speed)
        self.seed, self.index = int(seed), int(index)
        self.name = f"{self.env_id}-s{self.seed}"
        origin, yaw = ego_origin(env.vehicle.position, env.vehicle.heading)
        self.route = build_route(env, self.sc, origin)
        install = install_expert_ego if self.expert else install_planned_ego
        self.ego = install(env, self.route.lanes)
        self.lanes = env.road.network.lanes_list()
        self.state = EgoState(float(origin[0]), float(origin[1]), yaw, float(self.ego.speed))
        self.step_index = 0
        self.limit_steps = int(round(time_limit_s(env, self.sc) / self.dt))
        self.observer = HighwayObserver(env, self.env_id, self.route, self.cfg, self.name, self.seed, self.weather)
        self.observer.record_ego(0.0, self.state)
        self.s_max = self.route.start_s
        self.on_road_progress = 0.0
        self.off_road, self.blocked_steps = False, 0
        self.infractions: list[dict] = []
        self.contacts: list[dict] = []
        self.ended = None
        self.frames: list[dict] = []
        self._check_off_road(self.state, 0.0)
        return self._observe()

    def _observe(self):
        sample = self.observer.render(self.step_index, self.dt)
        self.sample = sample
        return sample

    def step(self, plan=None):
        """Track ``plan`` ((6,2) ego frame of the last observation, m) for one re-planning period;
        the expert ego ignores it (pass None) -> the next observation."""
        if self.ended is not None:
            raise RuntimeError(f"HighwayEpisode.step after the episode ended ({self.ended}); call reset")
        plan_global = None
        if not self.expert:
            plan = np.clip(check_plan(plan, "highway-env plan"), -PLAN_LIMIT, PLAN_LIMIT)
            self.ego.set_plan(plan)
            plan_global = plan_to_global(plan, self.state)
        self._frame(plan_global)
        for _ in range(self.steps_per_replan):
            _, _, terminated, _, _ = self.env.step(None)
            self.step_index += 1
            self.state = self._read_ego(self.state)
            t = round(self.step_index * self.dt, 2)
            self.observer.record_ego(t, self.state)
            self._monitor(self.state, t)
            if self.ended is None and terminated:
                # highway-env's own end without a crash counts as arrival only where our route
                # progress is at the goal (intersection: 25 m into the exit at the box centre)
                self.ended = "goal" if self.s_max >= self.route.goal_s - GOAL_TOLERANCE_M else "env_terminated"
            if self.ended is None and self.step_index >= self.limit_steps:
                self.ended = "time_limit"
            if self.ended is not None:
                break
        return self._observe()

    def _read_ego(self, prev: EgoState) -> EgoState:
        if not self.expert:
            return self.ego.state
        xy, yaw = ego_origin(self.ego.position, self.ego.heading)
        v = float(self.ego.speed)
        return EgoState(float(xy[0]), float(xy[1]), yaw, v, (v - prev.speed) / self.dt,
                        float(np.angle(np.exp(1j * (yaw - prev.yaw)))) / self.dt)

    # -- infractions --------------------------------------------------------------------------

    def _check_off_road(self, state: EgoState, t: float) -> bool:
        corners = global_to_hw(ego_corners(state.xy, np.array(state.yaw)))
        off = not all(any(lane.on_lane(c, margin=OFF_ROAD_MARGIN_M) for lane in self.lanes) for c in corners)
        if off and not self.off_road:
            self.infractions.append({"kind": "off_road", "time_s": t, "xy": _place(state)})
        self.off_road = off
        return off

    def _monitor(self, state: EgoState, t: float) -> None:
        off = self._check_off_road(state, t)
        s, d = self.route.path.project(state.xy)
        s = float(s)
        if s > self.s_max:
            if not off:
                goal = self.route.goal_s
                self.on_road_progress += min(s, goal) - min(self.s_max, goal)
            self.s_max = s
        if self.ego.crashed and not any(i["kind"].startswith("collision") for i in self.infractions):
            self._collision(state, t)
        if abs(float(d)) > DEVIATION_M and self.ended is None:
            self.infractions.append({"kind": "route_deviation", "time_s": t, "xy": _place(state)})
            self.ended = "route_deviation"
        self.blocked_steps = self.blocked_steps + 1 if state.speed < BLOCKED_SPEED else 0
        if self.blocked_steps * self.dt >= BLOCKED_S - 1e-9 and self.ended is None:
            self.infractions.append({"kind": "scenario_timeout", "time_s": t, "xy": _place(state)})
            self.ended = "scenario_timeout"
        if self.ended is None and self.s_max >= self.route.goal_s:
            self.ended = "goal"

    def _collision(self, state: EgoState, t: float) -> None:
        from highway_env.vehicle.objects import Obstacle  # optional: highway-env, the [highway] extra

        others = [o for o in list(self.env.road.vehicles) + list(self.env.road.objects) if o is not self.ego and o.crashed]
        rec = {"time_s": t, "xy": _place(state), "object": "vehicle", "type": None, "at_fault": None}
        if others:
            hit = min(others, key=lambda o: float(np.linalg.norm(o.position - self.ego.position)))
            static = isinstance(hit, Obstacle)
            label = CLASS["barrier" if static else "car"]
            size = (hit.WIDTH, hit.LENGTH, SIZES["barrier" if static else "car"][2])
            kind = collision_type(state.xy, state.yaw, state.speed, hw_to_global(hit.position), -float(hit.heading),
                                  size, float(hit.speed), label)
            rec.update(object="static" if static else "vehicle", type=kind, at_fault=at_fault(kind, self.off_road))
        self.contacts.append(dict(rec))
        self.infractions.append({"kind": f"collision_{rec['object']}", **rec})
        self.ended = "collision"

    # -- outputs ------------------------------------------------------------------------------

    @property
    def route_completion(self) -> float:
        return float(np.clip(self.on_road_progress / max(self.route.length_m, 1e-6), 0.0, 1.0))

    @property
    def progress_m(self) -> float:
        """Metres along the route from the start (on road or not), capped at the goal."""
        return float(max(0.0, min(self.s_max, self.route.goal_s) - self.route.start_s))

    def record(self) -> dict:
        score = route_score(self.route_completion, self.infractions)
        kinds = [i["kind"] for i in self.infractions]
        return {"name": self.name, "index": self.index, "seed": self.seed, "env": self.env_id, "road_type": self.env_id,
                "maneuver": maneuver_of(self.route), "abilities": list(self.sc.abilities),
                "duration_s": self.limit_steps * self.dt, "length_m": self.route.length_m, "end": self.ended,
                "end_time_s": round(self.step_index * self.dt, 2), **score,
                "collision": any(k.startswith("collision") for k in kinds), "arrived": self.ended == "goal",
                "progress_m": self.progress_m, "off_road": kinds.count("off_road"),
                "infractions": self.infractions, "contacts": self.contacts}

    def _frame(self, plan_global) -> None:
        """What a video frame draws at this re-planning step (G frame)."""
        objs = [o for o in list(self.env.road.vehicles) + list(self.env.road.objects) if o is not self.ego]
        self.frames.append({"t": round(self.step_index * self.dt, 2), "ego": [self.state.x, self.state.y, self.state.yaw],
                            "objects": [[*hw_to_global(o.position).tolist(), -float(o.heading), o.WIDTH, o.LENGTH] for o in objs],
                            "plan_global": None if plan_global is None else plan_global.tolist(),
                            "route_completion": self.route_completion, "speed": float(self.state.speed)})  # the video's status


def _place(state: EgoState) -> list:
    return [round(float(state.x), 2), round(float(state.y), 2)]
