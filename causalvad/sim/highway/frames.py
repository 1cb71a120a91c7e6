"""Frames: highway-env's -> our global frame -> the ego frame, and map lines from its lanes.

highway-env draws on a screen: x east, y *south* (pygame's y points down), heading from +x
towards +y, i.e. clockwise seen from above; vehicles drive on the right (``road/lane.py``:
a lane's lateral axis is its direction turned by +90 deg in that frame, which is its right side;
``vehicle/kinematics.py``: heading += v sin(beta) / (L/2) dt, a positive steering turns right).
Its ``position`` is the centre of a vehicle's box.

Our global frame G (the frame of ``DrivingSample.ego_pose`` and of the controller) is the
mirror image, right-handed as the world's: X = x, Y = -y (metres), yaw = -heading (rad, from +X
counter-clockwise). The ego's origin is the reference point of our bicycle, ``EGO_CENTRE_AHEAD``
(0.5 m) behind its box centre, as in the world; the ego frame is ``world.frames.EgoFrame`` at that
origin (x right, y forward).

Map lines: every lane side highway-env paints (``LineType``; side 0 at lateral -w/2, side 1 at
+w/2, as ``road/graphics.py`` draws them) becomes a polyline sampled every ``LINE_SPACING_M``:
STRIPED -> divider (label 0, white paint), CONTINUOUS / CONTINUOUS_LINE -> boundary (label 2, curb).
"""

from __future__ import annotations

import numpy as np
import shapely

from causalvad.geometry import MAP_POINTS, resample_polyline
from causalvad.world.expert import EGO_CENTRE_AHEAD
from causalvad.world.frames import MIN_MAP_PIECE, RANGE_BOX, EgoFrame

LINE_SPACING_M = 1.0
NEAR_M = 40.0  # points kept before clipping: the range's half diagonal (33.5 m) plus a margin


def hw_to_global(xy) -> np.ndarray:
    """highway-env positions (...,2) -> G (...,2): the y axis flips."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy[..., 0], -xy[..., 1]], axis=-1)


def global_to_hw(xy) -> np.ndarray:
    return hw_to_global(xy)  # the mirror is its own inverse


def heading_to_yaw(heading):
    """highway-env heading (rad, clockwise from above) -> G yaw (rad, counter-clockwise)."""
    return -np.asarray(heading, dtype=np.float64)


def ego_origin(centre_hw, heading: float) -> tuple[np.ndarray, float]:
    """The ego's box centre (highway-env, (2,)) and heading -> its origin (G, (2,)) and G yaw."""
    yaw = float(heading_to_yaw(heading))
    return hw_to_global(centre_hw) - EGO_CENTRE_AHEAD * np.array([np.cos(yaw), np.sin(yaw)]), yaw


def ego_centre_hw(origin_g, yaw: float) -> np.ndarray:
    """Inverse of ``ego_origin``: G origin and yaw -> highway-env box centre (2,)."""
    return global_to_hw(np.asarray(origin_g, float) + EGO_CENTRE_AHEAD * np.array([np.cos(yaw), np.sin(yaw)]))


def line_kind(line_type: int):
    """highway-env LineType -> (label, paint), or None when the side is not painted."""
    from highway_env.road.lane import LineType  # optional: highway-env, the [highway] extra

    if line_type == LineType.STRIPED:
        return 0, "white"
    if line_type in (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE):
        return 2, "curb"
    return None


def lane_lines(network) -> list[tuple[int, str, np.ndarray]]:
    """Every painted lane side of a highway-env RoadNetwork -> [(label, paint, (P,2) G points)]."""
    out = []
    for to in network.graph.values():
        for lane_group in to.values():
            for lane in lane_group:
                length = float(lane.length)
                s = np.linspace(0.0, length, max(2, int(np.ceil(length / LINE_SPACING_M)) + 1))
                for side in (0, 1):
                    kind = line_kind((lane.line_types or [0, 0])[side])
                    if kind is None:
                        continue
                    pts = np.array([lane.position(si, (side - 0.5) * lane.width_at(si)) for si in s])
                    out.append((kind[0], kind[1], hw_to_global(pts)))
    return out


def _runs(mask: np.ndarray) -> list[slice]:
    """Contiguous True runs of a boolean (P,) array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [slice(a, b) for a, b in zip(edges[0::2], edges[1::2])]


def clip_lines(lines, frame: EgoFrame):
    """Global lines -> (polylines (M,20,2), labels (M,), pieces [(label, paint, (P,2))]) in the ego
    frame, cut to the perception range (as ``world.frames.clip_map`` cuts the world's map)."""
    polylines, labels, pieces = [], [], []
    for label, paint, pts_g in lines:
        near = np.linalg.norm(pts_g - frame.origin, axis=1) < NEAR_M
        if not near.any():
            continue
        for run in _runs(near):
            if run.stop - run.start < 2:
                continue
            geom = shapely.LineString(frame.points(pts_g[run])).intersection(RANGE_BOX)
            for g in getattr(geom, "geoms", [geom]):
                if isinstance(g, shapely.LineString) and not g.is_empty and g.length >= MIN_MAP_PIECE:
                    c = np.asarray(g.coords)
                    polylines.append(resample_polyline(c, num=MAP_POINTS))
                    labels.append(label)
                    pieces.append((label, paint, c))
    if polylines:
        return np.stack(polylines), np.array(labels, dtype=np.int64), pieces
    return np.zeros((0, MAP_POINTS, 2)), np.zeros(0, dtype=np.int64), pieces
