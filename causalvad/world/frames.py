"""Key frames of a simulated scene -> DrivingSample (ego frame at t=0, 0.5 s steps).

Frame k of a scene is taken at sim time t_k = 2.0 + 0.5 k s (2 s of history are simulated
before the first key frame, 3 s of future after the last one).

Context keys (``DrivingSample.context``; the metrics split by them). Frame-level flags look
at the perception range (x +-15 m, y +-30 m) at t=0 and, where stated, the 3 s future:

  split (str), scene_index (int: the scene's number within its shard), frame_index (int)
  road_type (str): straight / curve / intersection / t_junction
  maneuver (str): the scene's route: straight / left / right
  intersection (bool): the junction box (20 m x 20 m) overlaps the perception range and is not
    behind the ego (the ego approaches it or is inside it)
  crosswalk (bool): a pedestrian crossing overlaps the perception range
  pedestrian (bool): a pedestrian is in range
  crossing_pedestrian (bool): a pedestrian in range walks across the ego's route within 3 s
  jaywalk (bool): a jaywalker (crossing away from any crosswalk) is in range, crossing within 3 s
  barriers / cones / construction_vehicle (bool): one is in range
  construction (bool): any of the three is in range
  lead_braking (bool): the lead car is in range and its speed drops by > 1 m/s within 3 s
  cut_in (bool): a cut-in car is in range and enters the ego lane (|d| < 1.75 m) within 3 s
    while it was outside it at t=0
  crossing_traffic (bool): a crossing car is in range at t=0 or within 3 s
  decelerating (bool): speed(t) - min(speed over the 3 s future) > ``decel_threshold`` m/s
  speed (float m/s), speed_change (float m/s): speed(t+3 s) - speed(t),
  min_future_speed (float m/s)
  weather (float in [0,1]), density (str: low / medium / high)
  ego_inertia, straight_bias, intersection_decel, co_occurrence, map_inertia (float): the knobs
  scene_* (bool): the scene-level latents drawn (scene_pedestrians, scene_jaywalk,
    scene_lead_braking, scene_crossing_traffic, scene_cut_in, scene_barriers, scene_cones,
    scene_construction_vehicle, scene_midblock_crosswalk, scene_equilibrium_start, scene_coupled:
    the co-occurrence regime, scene_ped_at_crosswalk, scene_crosswalk: the road has a crossing,
    scene_event_at_junction: the braking event is placed at the junction), plus
    scene_cruise (float m/s)
  onset, onset_correlate, onset_key_frame, onset_age_s, onset_response: onset scenes only
    (``causalvad.world.onset``)
"""

from __future__ import annotations

import numpy as np
import shapely

from causalvad.data.sample import DrivingSample
from causalvad.geometry import (
    FUTURE_STEPS,
    HISTORY_STEPS,
    MAP_POINTS,
    X_MAX,
    X_MIN,
    Y_MAX,
    Y_MIN,
    resample_polyline,
)
from causalvad.world.agents import CLASS
from causalvad.world.command import frame_command
from causalvad.world.config import WorldConfig
from causalvad.world.raster import render_raster
from causalvad.world.roads import JUNCTION_HALF
from causalvad.world.simulate import SimulatedScene

RANGE_BOX = shapely.box(X_MIN, Y_MIN, X_MAX, Y_MAX)
MIN_MAP_PIECE = 1.0  # m: shorter pieces of a clipped map line are dropped


class EgoFrame:
    """Global -> ego frame at one instant: x right, y forward (metres), yaw from +x (rad)."""

    def __init__(self, xy: np.ndarray, yaw: float):
        self.origin = np.asarray(xy, float)
        self.yaw = float(yaw)
        self.forward = np.array([np.cos(yaw), np.sin(yaw)])
        self.right = np.array([np.sin(yaw), -np.cos(yaw)])

    def points(self, xy: np.ndarray) -> np.ndarray:
        rel = np.asarray(xy, float) - self.origin
        return np.stack([rel @ self.right, rel @ self.forward], axis=-1)

    def vectors(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, float)
        return np.stack([v @ self.right, v @ self.forward], axis=-1)

    def angles(self, yaw) -> np.ndarray:
        return np.angle(np.exp(1j * (np.asarray(yaw) - self.yaw + np.pi / 2)))


def in_range(xy: np.ndarray, pad: float = 0.0) -> np.ndarray:
    return (xy[..., 0] >= X_MIN - pad) & (xy[..., 0] <= X_MAX + pad) & (xy[..., 1] >= Y_MIN - pad) & (xy[..., 1] <= Y_MAX + pad)


def clip_map(sim: SimulatedScene, frame: EgoFrame):
    """Map elements cut to the perception range -> (polylines (M,20,2), labels (M,), pieces):
    ``pieces`` keeps the dense clipped geometry (label, paint, (P,2)) for the sensors."""
    polylines, labels, pieces = [], [], []
    for element in sim.scene.road.elements:
        pts = frame.points(element.points)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if hi[0] < X_MIN or lo[0] > X_MAX or hi[1] < Y_MIN or lo[1] > Y_MAX:
            continue
        if element.closed:
            geom = shapely.Polygon(pts).intersection(RANGE_BOX)
            parts = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, shapely.Polygon) and not g.is_empty and g.area > 0.5]
            coords = [np.asarray(g.exterior.coords) for g in parts]
        else:
            geom = shapely.LineString(pts).intersection(RANGE_BOX)
            parts = [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, shapely.LineString) and not g.is_empty and g.length >= MIN_MAP_PIECE]
            coords = [np.asarray(g.coords) for g in parts]
        for c in coords:
            polylines.append(resample_polyline(c, num=MAP_POINTS))
            labels.append(element.label)
            pieces.append((element.label, element.paint, c))
    if polylines:
        return np.stack(polylines), np.array(labels, dtype=np.int64), pieces
    return np.zeros((0, MAP_POINTS, 2)), np.zeros(0, dtype=np.int64), pieces


def can_bus_vector(xy, yaw, speed, accel, yaw_rate, prev_xy, prev_yaw) -> np.ndarray:
    """VAD/BEVFormer CAN-bus vector (see DrivingSample): translation and yaw change since the
    previous key frame; rotation as the quaternion of the heading (nuScenes vehicle frame,
    x forward); acceleration, rotation rate and velocity in that frame (x forward, y left,
    z up; gravity removed)."""
    can = np.zeros(18)
    if prev_xy is not None:
        can[0:2] = xy - prev_xy
        can[17] = np.degrees(np.angle(np.exp(1j * (yaw - prev_yaw))))
    can[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    can[7:10] = [accel, speed * yaw_rate, 0.0]
    can[10:13] = [0.0, 0.0, yaw_rate]
    can[13:16] = [speed, 0.0, 0.0]
    can[16] = yaw % (2 * np.pi)
    return can


def build_frames(sim: SimulatedScene, cfg: WorldConfig, split: str, scene_index: int, scene_name: str,
                 num_frames: int, sensors, seed_seq: np.random.SeedSequence, first_frame: int = 0,
                 common_noise: bool = False) -> list[DrivingSample]:
    """The first ``num_frames`` key frames of ``sim`` as validated DrivingSamples.

    ``first_frame`` > 0 skips the frames before it (their sensors are not rendered; the CAN bus
    still measures from the previous key frame). ``common_noise``: sensor noise drawn the same
    whatever the content (see ``render_raster``), for paired scenes.
    """
    scene, ego, tracks = sim.scene, sim.ego, sim.tracks
    per_step = int(round(0.5 / scene.dt))  # sim steps per key-frame step
    history_steps = int(round(2.0 / scene.dt))
    latents = scene.latents
    labels_all = tracks.labels
    roles = np.array([sp.role for sp in tracks.specs])
    route_s = route_d = None
    if len(labels_all):
        route_s, route_d = scene.route.project(tracks.xy)
    ego_route_s, _ = scene.route.project(ego.xy)
    knobs = cfg.knobs()
    samples = []
    prev = None
    if first_frame > 0:
        i_prev = history_steps + (first_frame - 1) * per_step
        prev = (ego.xy[i_prev], ego.yaw[i_prev])
    frame_rngs = [np.random.default_rng(s) for s in seed_seq.spawn(num_frames)]
    for k in range(first_frame, num_frames):
        i = history_steps + k * per_step
        fr = EgoFrame(ego.xy[i], ego.yaw[i])
        hist_idx = i - per_step * np.arange(HISTORY_STEPS, 0, -1)
        fut_idx = i + per_step * np.arange(1, FUTURE_STEPS + 1)
        ego_future = fr.points(ego.xy[fut_idx])
        ego_history = fr.points(ego.xy[hist_idx])
        v, a, w = ego.speed[i], ego.accel[i], ego.yaw_rate[i]
        ego_status = np.array([0.0, v, -v * w, a, w])
        can = can_bus_vector(ego.xy[i], ego.yaw[i], v, a, w, None if prev is None else prev[0], None if prev is None else prev[1])
        prev = (ego.xy[i], ego.yaw[i])

        # Objects in range at t.
        xy_now = fr.points(tracks.xy[:, i]) if len(labels_all) else np.zeros((0, 2))
        visible = in_range(xy_now)
        idx = np.flatnonzero(visible)
        boxes = np.zeros((len(idx), 7))
        if len(idx):
            size = tracks.size[idx]
            boxes[:, 0:2] = xy_now[idx]
            boxes[:, 2] = size[:, 2] / 2
            boxes[:, 3:6] = size
            boxes[:, 6] = fr.angles(tracks.yaw[idx, i])
            vel_global = (tracks.xy[idx, i + 1] - tracks.xy[idx, i - 1]) / (2 * scene.dt)
            velocities = fr.vectors(vel_global)
            agent_future = fr.points(tracks.xy[idx][:, fut_idx])
            agent_future_yaw = fr.angles(tracks.yaw[idx][:, fut_idx])
            agent_history = fr.points(tracks.xy[idx][:, hist_idx])  # (N,4,2) at t = -2.0 ... -0.5 s
        else:
            velocities = np.zeros((0, 2))
            agent_future = np.zeros((0, FUTURE_STEPS, 2))
            agent_future_yaw = np.zeros((0, FUTURE_STEPS))
            agent_history = np.zeros((0, HISTORY_STEPS, 2))
        labels = labels_all[idx].astype(np.int64)
        map_polylines, map_labels, pieces = clip_map(sim, fr)

        # Context.
        fut_window = slice(i, fut_idx[-1] + 1)
        speed_future = ego.speed[fut_idx[0]: fut_idx[-1] + 1]
        decel = bool(v - speed_future.min() > cfg.decel_threshold)
        vis_labels = labels

        def role_flag(role, test):
            return bool(any(test(j) for j in idx if roles[j] == role))

        ctx = {
            "split": split, "scene_index": int(scene_index), "frame_index": int(k),
            "road_type": latents.road_type, "maneuver": latents.maneuver,
            "intersection": bool(scene.road.junction is not None and _box_overlaps(fr, scene.road.junction)),
            "crosswalk": bool(any(lab == 1 for lab in map_labels.tolist())),
            "pedestrian": bool((vis_labels == CLASS["pedestrian"]).any()),
            "barriers": bool((vis_labels == CLASS["barrier"]).any()),
            "cones": bool((vis_labels == CLASS["traffic_cone"]).any()),
            "construction_vehicle": bool((vis_labels == CLASS["construction_vehicle"]).any()),
            "lead_braking": role_flag("lead", lambda j: tracks.speed[j, i] - tracks.speed[j, fut_window].min() > 1.0),
            "cut_in": role_flag("cut_in", lambda j: abs(route_d[j, i]) >= 1.75 and (np.abs(route_d[j, fut_window]) < 1.75).any()),
            "crossing_traffic": bool(any(roles[j] == "crossing" for j in idx)) or _role_enters(tracks, roles, "crossing", fr, fut_idx),
            "crossing_pedestrian": role_flag("pedestrian", lambda j: _crosses_route(route_s, route_d, ego_route_s, j, i, fut_window))
            or role_flag("jaywalker", lambda j: _crosses_route(route_s, route_d, ego_route_s, j, i, fut_window)),
            "jaywalk": role_flag("jaywalker", lambda j: _crosses_route(route_s, route_d, ego_route_s, j, i, fut_window)),
            "decelerating": decel,
            "speed": float(v), "speed_change": float(ego.speed[fut_idx[-1]] - v), "min_future_speed": float(speed_future.min()),
            "weather": float(latents.weather), "density": latents.density,
        }
        ctx["construction"] = bool(ctx["barriers"] or ctx["cones"] or ctx["construction_vehicle"])
        ctx.update(knobs)
        ctx["scene_crosswalk"] = bool(scene.road.crosswalks)
        ctx.update({k2: (bool(v2) if isinstance(v2, (bool, np.bool_)) else float(v2)) for k2, v2 in latents.as_context().items()})

        sample = DrivingSample(
            token=f"{scene_name}-{k:02d}", scene=scene_name, timestamp=0.5 * k,
            ego_pose=np.array([ego.xy[i, 0], ego.xy[i, 1], ego.yaw[i]]),
            ego_history=ego_history, ego_future=ego_future, ego_future_mask=np.ones(FUTURE_STEPS, dtype=bool),
            ego_status=ego_status, can_bus=can,
            command=frame_command(cfg.command_source, ego_future, scene.route, ego.xy[i], ego.yaw[i], v, cfg.route_command_horizon_s),
            boxes=boxes, velocities=velocities, labels=labels,
            agent_future=agent_future, agent_future_yaw=agent_future_yaw,
            agent_future_mask=np.ones((len(idx), FUTURE_STEPS), dtype=bool), agent_history=agent_history,
            map_polylines=map_polylines, map_labels=map_labels, context=ctx,
        )
        rng = frame_rngs[k]
        if "raster" in sensors:
            prev_xy = fr.points(tracks.xy[idx, i - per_step]) if len(idx) else np.zeros((0, 2))
            prev_yaw = fr.angles(tracks.yaw[idx, i - per_step]) if len(idx) else np.zeros(0)
            sample.raster = render_raster(boxes, prev_xy, prev_yaw, tracks.reflectivity[idx], pieces, latents.weather, cfg, rng,
                                          common_noise=common_noise)
        if "camera" in sensors:
            from causalvad.world.cameras import render_cameras  # heavy: Pillow, matplotlib

            sample.images, sample.intrinsics, sample.cam2ego = render_cameras(sim, fr, i, latents.weather, cfg, rng)
        samples.append(sample.validate(where=f"world split {split!r} scene {scene_name}"))
    return samples


def _box_overlaps(fr: EgoFrame, centre: np.ndarray) -> bool:
    """The junction box overlaps the perception range and the ego has not left it behind."""
    c = fr.points(centre)
    return bool(abs(c[0]) <= X_MAX + JUNCTION_HALF and -JUNCTION_HALF <= c[1] <= Y_MAX + JUNCTION_HALF)


def _role_enters(tracks, roles, role, fr, fut_idx) -> bool:
    for j in np.flatnonzero(roles == role):
        if in_range(fr.points(tracks.xy[j, fut_idx])).any():
            return True
    return False


def _crosses_route(route_s, route_d, ego_route_s, j, i, window) -> bool:
    """Pedestrian j is ahead of the ego and within 2 m of its route at some point of the window."""
    d = route_d[j, window]
    s = route_s[j, window]
    return bool(((np.abs(d) < 2.0) & (s > ego_route_s[i])).any())
