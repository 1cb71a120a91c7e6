"""highway-env state -> ``DrivingSample`` at every re-planning step (the sample contract).

Ego frame at the ego's origin (``frames``: 0.5 m behind highway-env's box centre, as the
world's ego), x right, y forward, metres, 0.5 s steps. Per field:

  ego_status (5,)  [0, v, -v w, a, w] as ``world.frames.build_frames`` writes it: v (m/s) the
                   ego's speed, a (m/s^2) and w (rad/s, G frame: > 0 left) the last 0.1 s step's
  can_bus (18,)    ``world.frames.can_bus_vector`` on the same kinematics, deltas since the previous
                   observation (0 at the episode start, as at a stored scene's first key frame)
  ego_history      the ego's origin at -2.0 ... -0.5 s; before the episode began, the start pose
                   extrapolated backwards at its start speed and heading (highway-env spawns cars
                   moving; the world simulates 2 s of history instead)
  ego_future       the *navigation future*: the route ahead at the ego's lateral offset, at
                   max(v, ``NAV_MIN_SPEED``) x 0.5 ... 3.0 s (so a car standing before a turn is
                   told about it); ``command`` is VAD's rule on it. No ground truth.
  boxes / labels   every other vehicle (car, height ``SIZES['car']``) and obstacle (barrier) whose
                   centre is in the perception range; highway-env's length / width; velocities
                   from its speed and heading
  agent_future     constant velocity, mask False (highway-env's future is unknown when rendered)
  map_polylines    the painted lane sides (``frames.lane_lines``), cut to the range
  raster (3,H,W)   ``world.raster.render_raster`` on those footprints and lines with the world's
                   noise model (the run's WorldConfig: grid, noise, dropout); weather 0 unless
                   given; the motion cue from each object's pose at the previous observation
                   (0.5 s earlier; extrapolated for a new one); reflectivity drawn per object
                   from U(0.3, 0.9) as the world draws it
  context          env id, seed, frame index, speed, closed_loop True
"""

from __future__ import annotations

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import FUTURE_STEPS, HISTORY_STEPS, STEP_S, command_from_future
from causalvad.sim.highway.frames import clip_lines, hw_to_global, lane_lines
from causalvad.world.agents import CLASS, SIZES
from causalvad.world.frames import EgoFrame, can_bus_vector, in_range
from causalvad.world.raster import render_raster

NAV_MIN_SPEED = 5.0  # m/s: the navigation future reaches at least 15 m ahead
SENSOR_STREAM = 7  # SeedSequence stream of the sensor noise (a per-episode constant)


class HighwayObserver:
    """Renders one episode's observations. ``ego_log`` gets ``record_ego`` after every sim step."""

    def __init__(self, env, env_id: str, route, cfg, name: str, seed: int, weather: float = 0.0):
        if "raster" not in cfg.sensors:
            raise ValueError(f"the highway-env adapter renders the BEV raster only; the planner's world has "
                             f"sensors={cfg.sensors!r} (train on a world with 'raster' in sensors)")
        self.env, self.env_id, self.route, self.cfg, self.name, self.seed = env, env_id, route, cfg, name, int(seed)
        self.weather = float(weather)
        self.lines = lane_lines(env.road.network)
        self.ego_log: list[tuple] = []  # (t, x, y, yaw, speed, accel, yaw_rate), G frame
        self.prev_pose: dict = {}  # object -> (centre G (2,), yaw) at the previous observation
        self.reflectivity: dict = {}
        self.refl_rng = np.random.default_rng(np.random.SeedSequence([SENSOR_STREAM, self.seed, 1]))
        self.prev_ego: tuple | None = None
        self.obs_index = 0

    def record_ego(self, t: float, state) -> None:
        self.ego_log.append((float(t), state.x, state.y, state.yaw, state.speed, state.accel, state.yaw_rate))

    def _ego_at(self, t: float) -> np.ndarray:
        """Ego origin (G) at time ``t``: the log's nearest step, or back-extrapolated before it."""
        log = self.ego_log
        t0, x0, y0, yaw0, v0 = log[0][:5]
        if t < t0 - 1e-9:
            return np.array([x0, y0]) - v0 * (t0 - t) * np.array([np.cos(yaw0), np.sin(yaw0)])
        times = np.array([e[0] for e in log])
        i = int(np.argmin(np.abs(times - t)))
        return np.array(log[i][1:3])

    def _objects(self):
        ego = self.env.vehicle
        return [v for v in self.env.road.vehicles if v is not ego] + list(self.env.road.objects)

    def _navigation_future(self, xy: np.ndarray, speed: float) -> np.ndarray:
        s, d = self.route.path.project(xy)
        ahead = max(speed, NAV_MIN_SPEED) * STEP_S * np.arange(1, FUTURE_STEPS + 1)
        return self.route.path.pose(float(s) + ahead, float(d))[0]

    def render(self, step: int, dt: float) -> DrivingSample:
        """The sample at sim ``step`` (time ``step * dt``); ``ego_log``'s last entry is the ego now."""
        from highway_env.vehicle.objects import Obstacle  # optional: highway-env, the [highway] extra

        t, x, y, yaw, v, a, w = self.ego_log[-1]
        xy = np.array([x, y])
        fr = EgoFrame(xy, yaw)
        history = fr.points(np.stack([self._ego_at(t - STEP_S * k) for k in range(HISTORY_STEPS, 0, -1)]))
        future = fr.points(self._navigation_future(xy, v))
        prev = self.prev_ego
        can = can_bus_vector(xy, yaw, v, a, w, None if prev is None else prev[0], None if prev is None else prev[1])
        self.prev_ego = (xy, yaw)

        objects = self._objects()
        n = len(objects)
        centre = hw_to_global(np.array([o.position for o in objects])) if n else np.zeros((0, 2))
        o_yaw = -np.array([o.heading for o in objects], dtype=np.float64)
        vel = hw_to_global(np.array([o.velocity for o in objects])) if n else np.zeros((0, 2))
        now_ego = fr.points(centre) if n else np.zeros((0, 2))
        idx = np.flatnonzero(in_range(now_ego)) if n else np.zeros(0, dtype=np.int64)
        boxes = np.zeros((len(idx), 7))
        labels = np.zeros(len(idx), dtype=np.int64)
        refl = np.zeros(len(idx))
        prev_xy, prev_yaw = np.zeros((len(idx), 2)), np.zeros(len(idx))
        for k, j in enumerate(idx):
            o = objects[j]
            static = isinstance(o, Obstacle)
            h = SIZES["barrier" if static else "car"][2]
            boxes[k] = [now_ego[j, 0], now_ego[j, 1], h / 2, o.WIDTH, o.LENGTH, h, fr.angles(o_yaw[j])]
            labels[k] = CLASS["barrier" if static else "car"]
            if o not in self.reflectivity:
                self.reflectivity[o] = float(self.refl_rng.uniform(0.3, 0.9))
            refl[k] = self.reflectivity[o]
            p_xy, p_yaw = self.prev_pose.get(o, (centre[j] - vel[j] * STEP_S, o_yaw[j]))
            prev_xy[k], prev_yaw[k] = fr.points(p_xy), fr.angles(p_yaw)
        velocities = fr.vectors(vel[idx]) if len(idx) else np.zeros((0, 2))
        times = STEP_S * np.arange(1, FUTURE_STEPS + 1)
        agent_future = (boxes[:, None, 0:2] + velocities[:, None, :] * times[None, :, None]) if len(idx) else np.zeros((0, FUTURE_STEPS, 2))
        agent_future_yaw = np.repeat(boxes[:, 6:7], FUTURE_STEPS, axis=1)
        self.prev_pose = {o: (centre[j], o_yaw[j]) for j, o in enumerate(objects)}

        map_polylines, map_labels, pieces = clip_lines(self.lines, fr)
        rng = np.random.default_rng(np.random.SeedSequence([SENSOR_STREAM, self.seed, 0, self.obs_index]))
        raster = render_raster(boxes, prev_xy, prev_yaw, refl, pieces, self.weather, self.cfg, rng)
        sample = DrivingSample(
            token=f"{self.name}-t{step:04d}", scene=self.name, timestamp=float(step * dt),
            ego_pose=np.array([x, y, yaw]), ego_history=history, ego_future=future,
            ego_future_mask=np.ones(FUTURE_STEPS, dtype=bool), ego_status=np.array([0.0, v, -v * w, a, w]),
            can_bus=can, command=command_from_future(future), boxes=boxes, velocities=velocities, labels=labels,
            agent_future=agent_future, agent_future_yaw=agent_future_yaw,
            agent_future_mask=np.zeros((len(idx), FUTURE_STEPS), dtype=bool),
            map_polylines=map_polylines, map_labels=map_labels, raster=raster,
            context={"split": f"highway:{self.env_id}", "env": self.env_id, "seed": self.seed,
                     "frame_index": self.obs_index, "speed": float(v), "weather": self.weather, "closed_loop": True},
        )
        self.obs_index += 1
        return sample.validate(where=f"highway-env {self.name}")
