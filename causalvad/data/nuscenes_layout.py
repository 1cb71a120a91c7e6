"""Conventions shared by the nuScenes export, the converter and the results writer.

Frames
  nuScenes ego frame: x forward, y left, z up (the devkit's ``ego_pose``).
  Our ego frame (``causalvad.geometry``): x right, y forward = the nuScenes ``LIDAR_TOP`` frame,
  which VAD's converter also uses. The export writes ``LIDAR_TOP`` at the ego origin rotated by
  -90 deg about z, so the lidar frame IS our ego frame; on real nuScenes the lidar sits 0.94 m
  ahead and 1.84 m above the ego origin and the converter works in that lidar frame (as VAD).
  A heading yaw (from +x, counter-clockwise) of the ego in a global frame is the yaw of the
  nuScenes ego x axis; our ego frame is that frame turned by -pi/2.

Classes
  The 10 detection classes map to nuScenes categories one way for the export (EXPORT_CATEGORY)
  and back through the devkit's own ``category_to_detection_name`` in the converter.

Errors
  ``require_path`` raises ``NuScenesDataError`` naming the missing file or folder, what to
  download and where it goes.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from pyquaternion import Quaternion

from causalvad.geometry import DETECTION_CLASSES

# Our class -> the nuScenes category the export writes (each maps back to the class through the
# devkit's category_to_detection_name).
EXPORT_CATEGORY = {
    "car": "vehicle.car",
    "truck": "vehicle.truck",
    "construction_vehicle": "vehicle.construction",
    "bus": "vehicle.bus.rigid",
    "trailer": "vehicle.trailer",
    "barrier": "movable_object.barrier",
    "motorcycle": "vehicle.motorcycle",
    "bicycle": "vehicle.bicycle",
    "pedestrian": "human.pedestrian.adult",
    "traffic_cone": "movable_object.trafficcone",
}
ATTRIBUTES = (
    "vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
    "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving",
)
# mmdetection3d's rule for the attribute of a detection (what VAD writes in its results file):
# moving above 0.2 m/s gets the class's moving attribute, otherwise its default.
MOVING_SPEED_MPS = 0.2
_MOVING_ATTRIBUTE = {
    "car": "vehicle.moving", "truck": "vehicle.moving", "construction_vehicle": "vehicle.moving",
    "bus": "vehicle.moving", "trailer": "vehicle.moving", "motorcycle": "cycle.with_rider",
    "bicycle": "cycle.with_rider", "pedestrian": "pedestrian.moving",
}
_DEFAULT_ATTRIBUTE = {
    "car": "vehicle.parked", "truck": "vehicle.parked", "construction_vehicle": "vehicle.parked",
    "bus": "vehicle.stopped", "trailer": "vehicle.parked", "motorcycle": "cycle.without_rider",
    "bicycle": "cycle.without_rider", "pedestrian": "pedestrian.standing",
    "barrier": "", "traffic_cone": "",
}

LIDAR_CHANNEL = "LIDAR_TOP"
# Map location written by the export (NuScenesMap accepts only the four real location names).
EXPORT_LOCATION = "boston-seaport"
# Map layers VAD's map ground truth reads, by our map class.
DIVIDER_LAYERS = ("road_divider", "lane_divider")
PED_CROSSING_LAYERS = ("ped_crossing",)
BOUNDARY_LAYERS = ("road_segment", "lane")

DOWNLOAD_HINT = (
    "Download nuScenes from https://www.nuscenes.org/nuscenes#download (registration needed): "
    "the metadata and key-frame blobs of {version} unpacked into {root} (giving {root}/{version}/ "
    "and {root}/samples/), the 'Map expansion pack (v1.3)' unpacked into {root}/maps/ (giving "
    "{root}/maps/expansion/<location>.json) and the 'CAN bus expansion' unpacked into {root} "
    "(giving {root}/can_bus/)."
)


class NuScenesDataError(FileNotFoundError):
    """A nuScenes root lacks a part the converter needs; the message says what to download."""


def require_path(path: Path, what: str, root: Path, version: str) -> Path:
    """Return ``path`` if it exists, else raise NuScenesDataError naming it and the download."""
    if not Path(path).exists():
        raise NuScenesDataError(
            f"{what} not found: {path}. " + DOWNLOAD_HINT.format(version=version, root=root)
        )
    return Path(path)


def attribute_for(class_name: str, speed_mps: float) -> str:
    """The attribute name a box of ``class_name`` moving at ``speed_mps`` gets (mmdet3d rule)."""
    if speed_mps > MOVING_SPEED_MPS and class_name in _MOVING_ATTRIBUTE:
        return _MOVING_ATTRIBUTE[class_name]
    return _DEFAULT_ATTRIBUTE[class_name]


def class_name(label: int) -> str:
    return DETECTION_CLASSES[int(label)]


def make_token(*parts) -> str:
    """Deterministic 32-hex token (the nuScenes token format) from any printable parts."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def yaw_quaternion(yaw: float) -> list[float]:
    """Rotation about +z by ``yaw`` rad as a (w, x, y, z) quaternion list."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def quaternion_yaw(q) -> float:
    """Yaw (rad) of the x axis rotated by the (w, x, y, z) quaternion ``q``, projected on the ground."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotation_matrix(q) -> np.ndarray:
    """(3,3) rotation of the (w, x, y, z) quaternion ``q``."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quaternion(r: np.ndarray) -> list[float]:
    """(w, x, y, z) of a (3,3) rotation matrix (w >= 0)."""
    q = Quaternion(matrix=np.asarray(r, dtype=np.float64), atol=1e-6)
    values = [q.w, q.x, q.y, q.z]
    return [-v for v in values] if values[0] < 0 else values


def transform(rotation_q, translation) -> np.ndarray:
    """(4,4) homogeneous transform from a (w,x,y,z) quaternion and a 3-vector."""
    out = np.eye(4)
    out[:3, :3] = rotation_matrix(rotation_q)
    out[:3, 3] = np.asarray(translation, dtype=np.float64)
    return out


# Our ego frame (x right, y forward) -> nuScenes ego frame (x forward, y left): Rz(-pi/2).
OURS_TO_NUSCENES_EGO = transform(yaw_quaternion(-math.pi / 2.0), [0.0, 0.0, 0.0])


def ego_to_global_ours(ego_pose) -> np.ndarray:
    """(3,3) 2-D transform from our ego frame to the global frame of a (x, y, heading yaw) pose."""
    x, y, yaw = (float(v) for v in ego_pose)
    a = yaw - math.pi / 2.0
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def apply_2d(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (3,3) 2-D transform to (..., 2) points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ matrix[:2, :2].T + matrix[:2, 2]
