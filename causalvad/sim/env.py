"""``DrivingEnv``: a gymnasium environment over the Causal Driving World.

    env = DrivingEnv(world_cfg, split="val")                  # a WorldConfig, or a world preset name
    env = gymnasium.make("causalvad.sim.env:causalvad/DrivingWorld-v0", world="nano", split="val")   # the same, registered
    env = gymnasium.make("causalvad.sim.env:causalvad/DrivingWorld-v0", data="WORLD")  # the world a store was made with
    obs, info = env.reset(seed=0, options={"route": 3})       # route 3 of the split
    obs, reward, terminated, truncated, info = env.step(plan)  # plan (6,2) ego frame, m

Importing this module registers ``causalvad/DrivingWorld-v0`` with gymnasium (``ENV_ID``); the
``module:id`` form above imports it for you. Its default world is the nano preset.

Each episode is one route (``sim.routes``: a scene drawn from the split's SCM, the expert's log
as its first 2 s and as its goal). An action is the planner's 6-step plan (positions at 0.5 ...
3.0 s, ego frame of the current observation: x right, y forward, m); the env tracks it with
``sim.controller`` on the world's kinematic bicycle at the world's rate (10 Hz) for
``sim_hz / replan_hz`` steps (default 2 Hz replanning: 5 steps), checking infractions at every
step (``sim.infractions``), then renders the next observation with the world's sensors
(``sim.observe``).

Agents replay their logged tracks (``reactive=False``, NAVSIM's non-reactive mode) or, with
``reactive=True``, the ego's lane group drives the world's IDM with the simulated ego as a
leader (``sim.reactive``).

Observation space (a gymnasium ``Dict`` of what a planner reads, float64 unless named):
  float arrays bounded by +-OBS_LIMIT: ego_status (5,), can_bus (18,), ego_history (4,2), ego_pose (3,), command Discrete(3), and the
  world's sensors: raster (C,H,W) float32 and/or images (6,3,H,W) uint8, intrinsics (6,3,3),
  cam2ego (6,4,4). The full ``DrivingSample`` (what the package's planners take) is
  ``env.unwrapped.sample`` (kept out of ``info``, which gymnasium's checker compares by value).
Action space: Box(-PLAN_LIMIT, PLAN_LIMIT, (6,2), float32).
Reward: the progress (m) made along the route on the road during the step (a plain, documented
  signal; the metrics are ``sim.driving_score`` and ``sim.pdms``, not the return).
Scoring a rollout driven from outside (docs/external_planners.md): record the route indices and
  the plans, answer the route's PDMS key frames (``env.unwrapped.pdms_observations()``) too, and
  ``sim.rollout.score_rollout`` (`causalvad score-rollout`) replays them into a DRIVE.json.
Termination: goal reached, route deviation, blocking or the route clock (``info["end"]``, the
  route's ``DrivingRules``: ``sim.profile``); truncation at the route's ``limit_step``: the
  legacy time limit (``time_limit``, ``routes.TIME_SLACK_S`` past the expert's arrival) or,
  under bench2drive, the end of the simulated log (``log_end``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from causalvad.geometry import FUTURE_STEPS, HISTORY_STEPS
from causalvad.sim.controller import EgoState, PlanTracker, bicycle_step, check_plan
from causalvad.sim.infractions import InfractionMonitor
from causalvad.sim.observe import render_observation
from causalvad.sim.pdms_frames import frame_observations
from causalvad.sim.profile import driving_rules
from causalvad.sim.reactive import ReactiveAgents
from causalvad.sim.roadmap import RoadGeometry
from causalvad.sim.routes import Route, draw_route
from causalvad.world.config import WorldConfig, check_split, world_preset
from causalvad.world.expert import EgoTrack
from causalvad.world.pairs_store import read_world_config

PLAN_LIMIT = 100.0  # m: a 3 s plan at 33 m/s
OBS_LIMIT = 1e6  # finite bounds of the float arrays (global metres, m/s, raster units all lie far inside)
ROUTE_POOL = 1_000_000  # route indices a seeded reset draws from
ENV_ID = "causalvad/DrivingWorld-v0"


class DrivingEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, world: WorldConfig | str = "nano", split: str = "val", reactive: bool = False, replan_hz: float = 2.0,
                 duration_s=None, rules=None, data=None):
        super().__init__()
        if data is not None:  # the world a store was generated with (its recorded config), e.g. for drive-compare
            world = read_world_config(data)
        world = world_preset(world) if isinstance(world, str) else world
        world.validate()
        self.world = world
        self.split = check_split(split)
        self.reactive = bool(reactive)
        per_replan = world.sim_hz / float(replan_hz)
        if replan_hz <= 0 or abs(per_replan - round(per_replan)) > 1e-9:
            raise ValueError(f"replan_hz={replan_hz}: must divide the world's sim_hz={world.sim_hz} (e.g. 2, 5, 10)")
        self.steps_per_replan = int(round(per_replan))
        self.duration_s = duration_s
        self.rules = driving_rules(rules)  # for the routes reset() draws; a given route brings its own
        self.observation_space = self._observation_space()
        self.action_space = spaces.Box(-PLAN_LIMIT, PLAN_LIMIT, shape=(FUTURE_STEPS, 2), dtype=np.float32)
        self.route: Route | None = None

    def _observation_space(self) -> spaces.Dict:
        box = lambda shape, dtype=np.float64: spaces.Box(-OBS_LIMIT, OBS_LIMIT, shape=shape, dtype=dtype)  # noqa: E731
        fields = {"ego_status": box((5,)), "can_bus": box((18,)), "ego_history": box((HISTORY_STEPS, 2)),
                  "ego_pose": box((3,)), "command": spaces.Discrete(3)}
        if "raster" in self.world.sensors:
            fields["raster"] = box((3, self.world.raster_height, self.world.raster_width), np.float32)
        if "camera" in self.world.sensors:
            fields["images"] = spaces.Box(0, 255, shape=(6, 3, self.world.image_height, self.world.image_width), dtype=np.uint8)
            fields["intrinsics"] = box((6, 3, 3))
            fields["cam2ego"] = box((6, 4, 4))
        return spaces.Dict(fields)

    @staticmethod
    def observation_of(sample) -> dict:
        out = {"ego_status": sample.ego_status.astype(np.float64), "can_bus": sample.can_bus.astype(np.float64),
               "ego_history": sample.ego_history.astype(np.float64), "ego_pose": sample.ego_pose.astype(np.float64),
               "command": int(sample.command)}
        if sample.raster is not None:
            out["raster"] = sample.raster
        if sample.images is not None:
            out.update(images=sample.images, intrinsics=sample.intrinsics.astype(np.float64), cam2ego=sample.cam2ego.astype(np.float64))
        return out

    # -- episode ------------------------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        split = check_split(options.get("split", self.split))
        if "route_object" in options:
            route = options["route_object"]
        else:
            index = options.get("route")
            index = int(self.np_random.integers(0, ROUTE_POOL)) if index is None else int(index)
            route = draw_route(self.world, split, index, options.get("duration_s", self.duration_s), rules=self.rules)
        self._start(route)
        sample = self._render()
        return self.observation_of(sample), self._info(sample, [])

    def pdms_observations(self, every_s: float = 2.0) -> list[tuple[int, dict]]:
        """[(sim step, observation)] of the current route's PDMS key frames: every ``every_s`` s of
        the *log* from the hand-over (the ego is the expert there), as `causalvad drive` scores them.
        A planner driven from outside answers each with a plan of that observation's ego frame
        (a rollout file's ``pdms_plan``, ``sim.rollout``); the closed loop does not depend on them."""
        if self.route is None:
            raise RuntimeError("DrivingEnv.pdms_observations before reset")
        return [(int(k), self.observation_of(s)) for k, s in frame_observations(self.route, self.world, every_s)]

    def _start(self, route: Route) -> None:
        self.route = route
        log = route.sim
        self.dt = route.dt
        self.step_index = route.start_step
        steps = log.ego.xy.shape[0]
        e = log.ego
        self.ego = EgoTrack(e.xy.copy(), e.yaw.copy(), e.speed.copy(), e.accel.copy(), e.yaw_rate.copy())
        k = route.start_step
        # The last applied controls are the log's of the step before the hand-over.
        self.ego.accel[k], self.ego.yaw_rate[k] = e.accel[k - 1], e.yaw_rate[k - 1]
        self.state = EgoState(float(e.xy[k, 0]), float(e.xy[k, 1]), float(e.yaw[k]), float(e.speed[k]),
                              float(e.accel[k - 1]), float(e.yaw_rate[k - 1]))
        self.agents = ReactiveAgents(log.tracks, k, self.dt) if self.reactive else None
        self.tracks = self.agents.tracks if self.reactive else log.tracks
        self.road = RoadGeometry(log.scene.road)
        self.monitor = InfractionMonitor(route, self.road)
        self.log_s = log.scene.route.project(log.ego.xy)[0]
        self.obs_index = 0
        self.cache: dict = {}
        self.history = {"t": [k * self.dt], "xy": [self.state.xy.tolist()], "yaw": [self.state.yaw], "speed": [self.state.speed]}
        self.plans: list = []
        self.end: str | None = None
        self._steps_total = steps

    def _render(self):
        sample = render_observation(self.route.sim, self.ego, self.tracks, self.step_index, self.world, self.route.split,
                                    self.route.name, self.route.sensor_seed, self.obs_index, self.log_s, self.cache)
        self.obs_index += 1
        self.sample = sample
        return sample

    def step(self, action):
        if self.route is None:
            raise RuntimeError("DrivingEnv.step before reset")
        if self.end is not None:
            raise RuntimeError(f"DrivingEnv.step after the episode ended ({self.end}); call reset")
        plan = check_plan(np.asarray(action, dtype=np.float64), "DrivingEnv.step action")
        plan = np.clip(plan, -PLAN_LIMIT, PLAN_LIMIT)
        tracker = PlanTracker(plan, self.state)
        # what a video frame shows beside the plan: the route's progress and off-lane share so far
        self.plans.append({"step": int(self.step_index), "plan_global": tracker.path.tolist(),
                           "route_completion": self.monitor.route_completion, "outside_share": self.monitor.outside_share})
        path = self.route.sim.scene.route
        before = self.monitor.on_road_progress
        new = []
        for j in range(self.steps_per_replan):
            accel, steer = tracker.control(self.state, j * self.dt, self.dt)
            prev = self.state
            self.state = bicycle_step(prev, accel, steer, self.dt)
            self.ego.accel[self.step_index], self.ego.yaw_rate[self.step_index] = self.state.accel, self.state.yaw_rate
            if self.reactive:
                s, d = path.project(prev.xy)
                self.agents.advance(float(s), float(d), prev.speed)
            self.step_index += 1
            k = self.step_index
            self.ego.xy[k], self.ego.yaw[k], self.ego.speed[k] = self.state.xy, self.state.yaw, self.state.speed
            self.ego.accel[k], self.ego.yaw_rate[k] = self.state.accel, self.state.yaw_rate  # last applied (see observe.py)
            new += self.monitor.update(k, self.state, self.tracks)
            for key, value in (("t", k * self.dt), ("xy", self.state.xy.tolist()), ("yaw", self.state.yaw), ("speed", self.state.speed)):
                self.history[key].append(value)
            if self.monitor.ended is not None or k >= self.route.limit_step:
                break
        terminated = self.monitor.ended is not None
        truncated = not terminated and self.step_index >= self.route.limit_step
        if terminated or truncated:
            self.end = self.monitor.ended or ("time_limit" if self.route.rules.time_limit == "expert_arrival" else "log_end")
        sample = self._render()
        reward = float(self.monitor.on_road_progress - before)
        return self.observation_of(sample), reward, terminated, truncated, self._info(sample, new)

    def _info(self, sample, new) -> dict:
        return {"token": sample.token, "time_s": float(self.step_index * self.dt), "step": int(self.step_index),
                "route": self.route.name, "route_completion": self.monitor.route_completion, "infractions": new,
                "end": self.end, "speed": float(self.state.speed)}


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=DrivingEnv)
