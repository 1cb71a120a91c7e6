"""Polygon collision check between the expert's box and every agent's box (shapely).

Used by the scene builder to guarantee that the expert never collides: a scene whose expert
touches an agent is repaired (the agent is removed and the expert re-driven) or redrawn.
"""

from __future__ import annotations

import numpy as np
import shapely

from causalvad.geometry import box_corners
from causalvad.world.expert import EGO_CENTRE_AHEAD, EGO_LENGTH, EGO_WIDTH


def ego_box_centre(xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return xy + EGO_CENTRE_AHEAD * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def colliding_agents(ego_xy: np.ndarray, ego_yaw: np.ndarray, agent_xy: np.ndarray, agent_yaw: np.ndarray,
                     agent_size: np.ndarray, margin: float = 0.0, steps: np.ndarray | None = None) -> np.ndarray:
    """(A,) bool: agent a overlaps the ego box (grown by ``margin`` m) at any of ``steps``.

    ego_xy (T,2), ego_yaw (T,), agent_xy (A,T,2), agent_yaw (A,T), agent_size (A,3) w, l, h.
    """
    num_agents, num_steps = agent_yaw.shape
    hit = np.zeros(num_agents, dtype=bool)
    if num_agents == 0:
        return hit
    steps = np.arange(num_steps) if steps is None else np.asarray(steps)
    centre = ego_box_centre(ego_xy[steps], ego_yaw[steps])  # (S,2)
    reach = np.hypot(EGO_LENGTH, EGO_WIDTH) / 2 + margin + np.hypot(agent_size[:, 0], agent_size[:, 1]) / 2
    dist = np.linalg.norm(agent_xy[:, steps] - centre[None], axis=-1)  # (A,S)
    agent_idx, step_idx = np.nonzero(dist < reach[:, None])
    if len(agent_idx) == 0:
        return hit
    ego_poly = shapely.polygons(box_corners(centre[step_idx], ego_yaw[steps][step_idx], EGO_WIDTH + 2 * margin, EGO_LENGTH + 2 * margin))
    agent_poly = shapely.polygons(box_corners(agent_xy[agent_idx, steps[step_idx]], agent_yaw[agent_idx, steps[step_idx]],
                                              agent_size[agent_idx, 0], agent_size[agent_idx, 1]))
    touching = shapely.intersects(ego_poly, agent_poly)
    hit[np.unique(agent_idx[touching])] = True
    return hit


def agents_overlap(xy_a: np.ndarray, yaw_a: np.ndarray, size_a: np.ndarray, xy_b: np.ndarray, yaw_b: np.ndarray,
                   size_b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(A,) bool: agent a of the first set overlaps some agent of the second (boxes grown by
    ``margin`` m each) at one of the T steps both sets share.

    xy_* (N,T,2) m, yaw_* (N,T) rad, size_* (N,3) w, l, h.
    """
    hit = np.zeros(len(xy_a), dtype=bool)
    if len(xy_a) == 0 or len(xy_b) == 0:
        return hit
    reach = (np.hypot(size_a[:, 0], size_a[:, 1])[:, None] + np.hypot(size_b[:, 0], size_b[:, 1])[None]) / 2 + 2 * margin
    dist = np.linalg.norm(xy_a[:, None] - xy_b[None], axis=-1)  # (A,B,T)
    ia, ib, it = np.nonzero(dist < reach[:, :, None])
    if len(ia) == 0:
        return hit
    poly_a = shapely.polygons(box_corners(xy_a[ia, it], yaw_a[ia, it], size_a[ia, 0] + 2 * margin, size_a[ia, 1] + 2 * margin))
    poly_b = shapely.polygons(box_corners(xy_b[ib, it], yaw_b[ib, it], size_b[ib, 0] + 2 * margin, size_b[ib, 1] + 2 * margin))
    hit[np.unique(ia[shapely.intersects(poly_a, poly_b)])] = True
    return hit
