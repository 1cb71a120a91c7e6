"""The road as the metrics read it: drivable area, lane strips and the junction box (shapely).

Built from a world ``RoadMap`` (global frame, metres). Every road of the world has two lanes
per direction, ``LANE_WIDTH`` wide, between curbs ``HALF_WIDTH`` from its centre line.

* drivable area: every centre line buffered by ``HALF_WIDTH`` with flat ends, plus at a junction
  the curb fillets between adjacent arms (the 3 m by 3 m corner squares of the junction box minus
  the curb's quarter circle). Parked cars stand beyond the curb: outside it.
* lanes: the four 3.5 m strips of each road centre line (a junction arm's strips stop at the
  junction box: like nuPlan's lane connectors, the box belongs to no single lane).
* intersection: the 20 m x 20 m junction box (NAVSIM's INTERSECTION layer, read by TTC).

``ego_areas`` answers, for ego box corners (..., 4, 2), what NAVSIM's ``_calculate_ego_area``
answers: in multiple lanes, in non-drivable area, and whether the rear axle is in the box.
"""

from __future__ import annotations

import numpy as np
import shapely

from causalvad.world.paths import Path
from causalvad.world.roads import ARMS, HALF_WIDTH, JUNCTION_HALF, LANE_WIDTH, RoadMap

_LANE_EDGES = (-HALF_WIDTH, -LANE_WIDTH, 0.0, LANE_WIDTH, HALF_WIDTH)


def _strip(centre: Path, d0: float, d1: float):
    """Polygon between the parallel lines d0 and d1 (left offsets, m) of ``centre``."""
    a, b = centre.offset(d0), centre.offset(d1)[::-1]
    return shapely.make_valid(shapely.Polygon(np.concatenate([a, b])))


class RoadGeometry:
    """drivable (Polygon), lanes (list of Polygon), junction (Polygon or None)."""

    def __init__(self, road: RoadMap):
        self.junction = None
        if road.junction is not None:
            c = np.asarray(road.junction, float)
            self.junction = shapely.box(c[0] - JUNCTION_HALF, c[1] - JUNCTION_HALF, c[0] + JUNCTION_HALF, c[1] + JUNCTION_HALF)
        pieces, self.lanes = [], []
        for line in road.centrelines:
            centre = Path(np.asarray(line, float))
            pieces.append(_strip(centre, -HALF_WIDTH, HALF_WIDTH))
            for d0, d1 in zip(_LANE_EDGES[:-1], _LANE_EDGES[1:]):
                lane = _strip(centre, d0, d1)
                if self.junction is not None:
                    lane = lane.difference(self.junction)
                if not lane.is_empty:
                    self.lanes.append(lane)
        if self.junction is not None:
            pieces += _fillets(np.asarray(road.junction, float), road.arms)
        self.drivable = shapely.union_all(pieces)
        shapely.prepare(self.drivable)
        for lane in self.lanes:
            shapely.prepare(lane)
        if self.junction is not None:
            shapely.prepare(self.junction)

    def on_road(self, xy: np.ndarray) -> np.ndarray:
        """(...,2) global points -> (...) bool: inside the drivable area (boundary counts as in)."""
        xy = np.asarray(xy, float)
        flat = xy.reshape(-1, 2)
        inside = shapely.intersects_xy(self.drivable, flat[:, 0], flat[:, 1])
        return inside.reshape(xy.shape[:-1])

    def ego_areas(self, corners: np.ndarray, rear_axle: np.ndarray) -> dict:
        """corners (T,4,2), rear_axle (T,2) -> dict of (T,) bool: multiple_lanes, non_drivable,
        in_intersection (NAVSIM's definitions: non-drivable when at least one corner is outside
        the drivable area; multiple lanes when more than one lane holds a corner and no lane holds
        all four)."""
        corners = np.asarray(corners, float)
        non_drivable = ~self.on_road(corners).all(axis=-1)
        if self.lanes:
            flat = corners.reshape(-1, 2)
            per_lane = np.stack([shapely.intersects_xy(lane, flat[:, 0], flat[:, 1]).reshape(corners.shape[:-1])
                                 for lane in self.lanes], axis=-1)  # (T,4,L)
            count = per_lane.sum(axis=1)  # (T,L) corners per lane
            multiple = ((count > 0).sum(axis=-1) > 1) & ~(count == 4).any(axis=-1)
        else:
            multiple = np.zeros(len(corners), bool)
        if self.junction is not None:
            rear = np.asarray(rear_axle, float).reshape(-1, 2)
            in_box = shapely.intersects_xy(self.junction, rear[:, 0], rear[:, 1])
        else:
            in_box = np.zeros(len(corners), bool)
        return {"multiple_lanes": multiple, "non_drivable": non_drivable, "in_intersection": in_box}


def _fillets(c: np.ndarray, arms: tuple) -> list:
    """The drivable corners of the junction box between adjacent arms (gap of one quarter turn)."""
    present = [a for a in ARMS if a in arms]
    out = []
    radius = JUNCTION_HALF - HALF_WIDTH
    for i, a in enumerate(present):
        b = present[(i + 1) % len(present)]
        if (ARMS[b] - ARMS[a]) % 4 != 1:
            continue
        ua = np.array([np.cos(ARMS[a] * np.pi / 2), np.sin(ARMS[a] * np.pi / 2)])
        ub = np.array([np.cos(ARMS[b] * np.pi / 2), np.sin(ARMS[b] * np.pi / 2)])
        corner = c + JUNCTION_HALF * (ua + ub)
        square = shapely.Polygon([c + HALF_WIDTH * (ua + ub), c + HALF_WIDTH * ub + JUNCTION_HALF * ua, corner,
                                  c + HALF_WIDTH * ua + JUNCTION_HALF * ub])
        out.append(square.difference(shapely.Point(corner).buffer(radius, quad_segs=16)))
    return out
