"""Ego-agent contact and nuPlan's collision types (the at-fault logic NAVSIM re-implements).

Ego pose = its origin (the rear-axle point of the world's kinematic bicycle); its box is the
VAD box, ``EGO_LENGTH`` x ``EGO_WIDTH`` m centred ``EGO_CENTRE_AHEAD`` m ahead of the origin, unless
a ``box`` (length, width, centre ahead; ``profile.EGO_BOXES``) is given (NAVSIM's, for PDMS).
Box corners in ``causalvad.geometry.box_corners`` order: front-left, rear-left, rear-right,
front-right, so the front bumper is the edge corner 0 - corner 3 (as in nuPlan's polygons).

Collision type of a contact, in nuPlan's order of tests:
  stopped_ego     ego speed <= 0.05 m/s
  stopped_track   the agent's speed <= 0.05 m/s, or it is a static object
  active_rear     the agent's centre is behind the ego (> 150 deg off the ego heading)
  active_front    the ego's front bumper edge touches the agent's box
  active_lateral  otherwise
At fault: active_front, stopped_track, or active_lateral while the ego is in multiple lanes or
outside the drivable area. Barriers and traffic cones are static objects (NAVSIM scores a
collision with one 0.5); every other class is an agent (vehicle, pedestrian, bicycle: 0).
"""

from __future__ import annotations

import numpy as np
import shapely

from causalvad.geometry import box_corners
from causalvad.world.agents import CLASS
from causalvad.world.expert import EGO_CENTRE_AHEAD, EGO_LENGTH, EGO_WIDTH

STOPPED_SPEED = 5e-2  # m/s, nuPlan's collision-type threshold
STATIC_LABELS = (CLASS["barrier"], CLASS["traffic_cone"])
AHEAD_DEG = 30.0  # nuPlan is_agent_ahead tolerance
BEHIND_DEG = 150.0  # nuPlan is_agent_behind tolerance


VAD_BOX = (EGO_LENGTH, EGO_WIDTH, EGO_CENTRE_AHEAD)


def ego_corners(xy: np.ndarray, yaw: np.ndarray, box: tuple | None = None) -> np.ndarray:
    """Ego origin (...,2) m, yaw (...) rad -> box corners (...,4,2)."""
    length, width, _ = box or VAD_BOX
    return box_corners(ego_centre(xy, yaw, box), np.asarray(yaw, float), width, length)


def ego_centre(xy: np.ndarray, yaw: np.ndarray, box: tuple | None = None) -> np.ndarray:
    """Ego origin (...,2) m, yaw (...) rad -> box centre (...,2) m."""
    ahead = (box or VAD_BOX)[2]
    yaw = np.asarray(yaw, float)
    return np.asarray(xy, float) + ahead * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def relative_angle_deg(pose_xy, pose_yaw, point_xy) -> float:
    """|angle| (deg) between the heading ``pose_yaw`` and the direction pose -> point."""
    d = np.asarray(point_xy, float) - np.asarray(pose_xy, float)
    return float(abs(np.degrees(np.angle(np.exp(1j * (np.arctan2(d[1], d[0]) - pose_yaw))))))


def is_ahead(pose_xy, pose_yaw, point_xy) -> bool:
    return relative_angle_deg(pose_xy, pose_yaw, point_xy) < AHEAD_DEG


def is_behind(pose_xy, pose_yaw, point_xy) -> bool:
    return relative_angle_deg(pose_xy, pose_yaw, point_xy) > BEHIND_DEG


def contacts(ego_xy: np.ndarray, ego_yaw: np.ndarray, agent_xy: np.ndarray, agent_yaw: np.ndarray,
             agent_size: np.ndarray, box: tuple | None = None) -> list[tuple[int, int]]:
    """Every (step, agent) whose boxes touch. ego_xy (T,2), ego_yaw (T,); agent_xy (A,T,2),
    agent_yaw (A,T), agent_size (A,3) w, l, h. Sorted by step, then agent."""
    num_agents = len(agent_size)
    if num_agents == 0:
        return []
    length, width, _ = box or VAD_BOX
    centre = ego_centre(ego_xy, ego_yaw, box)
    reach = np.hypot(length, width) / 2 + np.hypot(agent_size[:, 0], agent_size[:, 1]) / 2
    dist = np.linalg.norm(agent_xy - centre[None], axis=-1)  # (A,T)
    a_idx, t_idx = np.nonzero(dist < reach[:, None] + 1e-6)
    if len(a_idx) == 0:
        return []
    ego_poly = shapely.polygons(box_corners(centre[t_idx], ego_yaw[t_idx], width, length))
    agent_poly = shapely.polygons(box_corners(agent_xy[a_idx, t_idx], agent_yaw[a_idx, t_idx],
                                              agent_size[a_idx, 0], agent_size[a_idx, 1]))
    hit = shapely.intersects(ego_poly, agent_poly)
    return sorted(zip(t_idx[hit].tolist(), a_idx[hit].tolist()))


def collision_type(ego_xy, ego_yaw: float, ego_speed: float, agent_xy, agent_yaw: float, agent_size,
                   agent_speed: float, agent_label: int, box: tuple | None = None) -> str:
    """nuPlan's type of one contact (see the module doc)."""
    if ego_speed <= STOPPED_SPEED:
        return "stopped_ego"
    if int(agent_label) in STATIC_LABELS or agent_speed <= STOPPED_SPEED:
        return "stopped_track"
    if is_behind(ego_xy, ego_yaw, agent_xy):
        return "active_rear"
    corners = ego_corners(np.asarray(ego_xy, float), np.asarray(ego_yaw, float), box)
    bumper = shapely.LineString([corners[0], corners[3]])
    agent_poly = shapely.Polygon(box_corners(np.asarray(agent_xy, float), np.asarray(agent_yaw, float),
                                             agent_size[0], agent_size[1]))
    if bumper.intersects(agent_poly):
        return "active_front"
    return "active_lateral"


def at_fault(kind: str, multiple_lanes_or_off_road: bool) -> bool:
    return kind in ("active_front", "stopped_track") or (kind == "active_lateral" and bool(multiple_lanes_or_off_road))


def object_kind(label: int) -> str:
    """pedestrian / vehicle / static (what Bench2Drive's penalties and NAVSIM's NC tell apart)."""
    label = int(label)
    if label in STATIC_LABELS:
        return "static"
    if label == CLASS["pedestrian"]:
        return "pedestrian"
    return "vehicle"
