"""A tiny hand-made driving world for the nuScenes tests (independent of causalvad.world).

Each scene is a straight two-lane road (14 m wide, divider in the middle) laid along a heading
``theta`` in its global frame, with a crosswalk across it; the ego drives its right lane at a
constant speed; ten agents (one per class) move at constant velocities along the road or stand
still at its side, so they enter and leave the perception range. Samples are cut from this
ground truth the way the sample contract states (ego frame x right, y forward; map polylines
cut to the range and resampled to 20 points; outlines cut 0.2 m inside the range as VAD does).
"""

from __future__ import annotations

import math

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import (
    CAMERAS,
    DETECTION_CLASSES,
    FUTURE_STEPS,
    X_MAX,
    X_MIN,
    Y_MAX,
    Y_MIN,
    command_from_future,
)

SPEED = 8.0  # ego m/s
ROAD_HALF_WIDTH = 7.0
CROSSWALK_Y = (70.0, 74.0)  # along the road, metres from the road origin
# (class, lateral x along the road frame, start s, speed along the road) - road frame: s forward
AGENTS = [
    ("car", 1.75, 12.0, 12.0),  # overtakes and leaves the range ahead
    ("truck", -1.75, 45.0, -6.0),  # oncoming
    ("construction_vehicle", 6.0, 30.0, 0.0),
    ("bus", 1.75, -20.0, 9.0),
    ("trailer", -1.75, 40.0, -5.0),
    ("barrier", 6.5, 20.0, 0.0),
    ("motorcycle", -1.75, -10.3, 3.0),
    ("bicycle", 5.0, 8.0, 4.0),
    ("pedestrian", 7.5, 33.0, 1.2),
    ("traffic_cone", 6.8, 10.0, 0.0),
]


def _rot(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def camera_rig(height: int = 8, width: int = 16):
    """intrinsics (6,3,3) and cam2ego (6,4,4) of a nuScenes-like rig in our ego frame."""
    yaws = {"CAM_FRONT": 0.0, "CAM_FRONT_RIGHT": -0.96, "CAM_FRONT_LEFT": 0.96,
            "CAM_BACK": math.pi, "CAM_BACK_LEFT": 1.92, "CAM_BACK_RIGHT": -1.92}
    k = np.array([[width * 0.8, 0, width / 2], [0, width * 0.8, height / 2], [0, 0, 1.0]])
    cam2ego = []
    for ch in CAMERAS:
        base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # cam x right, y down, z forward
        rz = np.eye(3)
        rz[:2, :2] = _rot(yaws[ch])
        m = np.eye(4)
        m[:3, :3] = rz @ base
        m[:3, 3] = [0.0, 1.0, 1.5]
        cam2ego.append(m)
    return np.tile(k, (6, 1, 1)), np.stack(cam2ego)


def _cut_line(coords_ego, rect):
    from shapely.geometry import LineString
    from shapely.ops import linemerge

    geom = LineString(coords_ego).intersection(rect)
    if geom.geom_type == "MultiLineString":
        geom = linemerge(geom)
    return [g for g in getattr(geom, "geoms", [geom]) if not g.is_empty and g.geom_type == "LineString"]


def _resample(line):
    return np.array([line.interpolate(d).coords[0] for d in np.linspace(0, line.length, 20)])


def make_scene(name: str, frames: int = 12, theta: float = 0.3, origin=(40.0, -25.0), images: bool = True) -> list[DrivingSample]:
    """The frames of one hand-made scene (global frame: road along heading ``theta`` from ``origin``)."""
    from shapely.geometry import Polygon, box

    origin = np.asarray(origin, dtype=np.float64)
    road_dir = np.array([math.cos(theta), math.sin(theta)])
    road_left = np.array([-math.sin(theta), math.cos(theta)])

    def road_to_global(x_lat, s):
        """Road frame (x lateral, right positive; s along the road) -> global."""
        return origin + np.outer(np.atleast_1d(s), road_dir).squeeze() - np.outer(np.atleast_1d(x_lat), road_left).squeeze()

    s_range = np.array([-300.0, 400.0])
    divider = np.stack([road_to_global(0.0, s) for s in np.linspace(*s_range, 50)])
    road = np.stack([road_to_global(x, s) for x, s in
                     [(-ROAD_HALF_WIDTH, s_range[0]), (ROAD_HALF_WIDTH, s_range[0]),
                      (ROAD_HALF_WIDTH, s_range[1]), (-ROAD_HALF_WIDTH, s_range[1])]])
    crossing = np.stack([road_to_global(x, s) for x, s in
                         [(-ROAD_HALF_WIDTH, CROSSWALK_Y[0]), (ROAD_HALF_WIDTH, CROSSWALK_Y[0]),
                          (ROAD_HALF_WIDTH, CROSSWALK_Y[1]), (-ROAD_HALF_WIDTH, CROSSWALK_Y[1])]])
    intrinsics, cam2ego = camera_rig()
    rect = box(X_MIN, Y_MIN, X_MAX, Y_MAX)
    inner = box(X_MIN + 0.2, Y_MIN + 0.2, X_MAX - 0.2, Y_MAX - 0.2)
    ego_yaw = theta  # heading along the road
    samples = []
    for t in range(frames):
        time = 0.5 * t

        def ego_xy(tt):
            return road_to_global(1.75, SPEED * tt)

        pose = np.array([*ego_xy(time), ego_yaw])
        to_ego_r = _rot(-(ego_yaw - math.pi / 2))

        def to_ego(p):
            return (np.asarray(p) - pose[:2]) @ to_ego_r.T

        history = np.stack([to_ego(ego_xy(time - 0.5 * k)) for k in (4, 3, 2, 1)])
        future = np.stack([to_ego(ego_xy(time + 0.5 * k)) for k in range(1, 7)])
        boxes, velocities, labels, fut, fut_yaw = [], [], [], [], []
        for cls, lat, s0, v in AGENTS:
            heading = theta if v >= 0 else theta + math.pi
            p = to_ego(road_to_global(lat, s0 + v * time))
            edge = 1e-3  # keep clear of the range edge, where float noise decides in or out
            if not (X_MIN + edge < p[0] < X_MAX - edge and Y_MIN + edge < p[1] < Y_MAX - edge):
                continue
            w, l, h = {"pedestrian": (0.7, 0.7, 1.8), "traffic_cone": (0.4, 0.4, 0.8), "barrier": (2.0, 0.5, 1.0),
                       "bicycle": (0.7, 1.8, 1.5), "motorcycle": (0.8, 2.1, 1.5)}.get(cls, (2.0, 5.0, 2.0))
            yaw_ego = heading - (ego_yaw - math.pi / 2)
            boxes.append([p[0], p[1], h / 2, w, l, h, (yaw_ego + math.pi) % (2 * math.pi) - math.pi])
            velocities.append(to_ego_r @ (road_dir * v))
            labels.append(DETECTION_CLASSES.index(cls))
            fut.append([to_ego(road_to_global(lat, s0 + v * (time + 0.5 * k))) for k in range(1, 7)])
            fut_yaw.append([boxes[-1][6]] * FUTURE_STEPS)
        lines, map_labels = [], []
        for piece in _cut_line(to_ego(divider), rect):
            lines.append(_resample(piece))
            map_labels.append(0)
        for label, polygon in ((1, crossing), (2, road)):
            local = Polygon(to_ego(polygon)).intersection(rect)
            if local.is_empty:
                continue
            ring = np.asarray(local.exterior.coords)
            for piece in _cut_line(ring, inner):
                lines.append(_resample(piece))
                map_labels.append(label)
        can_bus = np.zeros(18)
        if t > 0:
            can_bus[0:2] = ego_xy(time) - ego_xy(time - 0.5)
        can_bus[3:7] = [math.cos(ego_yaw / 2), 0, 0, math.sin(ego_yaw / 2)]
        can_bus[13] = SPEED  # nuScenes ego frame: x forward
        can_bus[16] = ego_yaw % (2 * math.pi)
        ys, xs = np.meshgrid(np.linspace(0, 1, 8), np.linspace(0, 1, 16), indexing="ij")
        image = np.stack([(ys * 200 + 20 * t) % 255, xs * 200, np.full_like(xs, 100.0)]).astype(np.uint8)
        n = len(boxes)
        samples.append(DrivingSample(
            token=f"{name}-{t:03d}", scene=name, timestamp=time, ego_pose=pose,
            ego_history=history, ego_future=future, ego_future_mask=np.ones(6, bool),
            ego_status=np.array([0.0, SPEED, 0.0, 0.0, 0.0]), can_bus=can_bus, command=command_from_future(future),
            boxes=np.array(boxes, dtype=np.float64).reshape(n, 7), velocities=np.array(velocities).reshape(n, 2),
            labels=np.array(labels, dtype=np.int64), agent_future=np.array(fut).reshape(n, 6, 2),
            agent_future_yaw=np.array(fut_yaw).reshape(n, 6), agent_future_mask=np.ones((n, 6), bool),
            map_polylines=np.array(lines).reshape(-1, 20, 2), map_labels=np.array(map_labels, dtype=np.int64),
            images=np.stack([image] * 6) if images else None,
            intrinsics=intrinsics if images else None, cam2ego=cam2ego if images else None,
            raster=None if images else np.zeros((1, 4, 4), np.float32),
            context={"road": "straight"},
        ).validate("hand-made sample"))
    return samples


def make_world(scenes: int = 2, frames: int = 12) -> list[DrivingSample]:
    out = []
    for k in range(scenes):
        out += make_scene(f"hand-{k}", frames=frames, theta=0.3 + 0.7 * k, origin=(40.0 * k, -25.0 + 10 * k))
    return out


# ----------------------------------------------------------------------------------------------
# Checks of the helper itself (its frames must be consistent, or the round trip proves nothing)
