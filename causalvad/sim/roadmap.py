"""The road as the metrics read it: drivable area, lane strips and the junction box (shapely).

Built from a world ``RoadMap`` (global frame, metres). Every road of the world has two lanes
per direction, ``LANE_WIDTH`` wide, between curbs ``HALF_WIDTH`` from its centre line.

* drivable area: every centre line buffered by ``HALF_WIDTH`` with flat ends, plus at a junction
  the curb fillets between adjacent arms (the 3 m by 3 m corner squares of the junction box minus
  the curb's quarter circle). Parked cars stand beyond the curb: outside it.
* lanes: the four 3.5 m strips of each road centre line; a junction arm's strips stop at the
  junction box, which belongs to no lane here (nuPlan's lane connectors do cover a junction:
  a box corner there counts towards no lane, so ``multiple_lanes`` is never set in the box).
  The two strips right of a centre line run along it, the two left of it against it
  (``lane_heading``).
* intersection: the 20 m x 20 m junction box (NAVSIM's INTERSECTION layer, read by TTC).

``outside_lanes`` and ``wrong_direction`` answer Bench2Drive's outside-route-lanes test for
the ego's box centre: beyond ``margin`` m outside the drivable area (a lane's half width plus
the margin from its centre line), and in a lane (outside the junction box) whose direction is
more than a given angle from the ego's heading.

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
        self.centres = [Path(np.asarray(line, float)) for line in road.centrelines]
        for centre in self.centres:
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

    def outside_lanes(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """(...,2) global points -> (...) bool: farther than ``margin`` m from the drivable area."""
        xy = np.asarray(xy, float)
        flat = xy.reshape(-1, 2)
        dist = shapely.distance(self.drivable, shapely.points(flat))
        return (dist > margin).reshape(xy.shape[:-1])

    def lane_heading(self, xy) -> float | None:
        """Direction (rad) of the lane holding the global point ``xy`` (2,), or None in the
        junction box or off every lane strip. Right of a centre line: along it; left: against."""
        xy = np.asarray(xy, float)
        if self.junction is not None and shapely.intersects_xy(self.junction, xy[0], xy[1]):
            return None
        best = None
        for centre in self.centres:
            s, d = centre.project(xy)
            s, d = float(s), float(d)
            if not (0.0 <= s <= centre.length and abs(d) <= HALF_WIDTH):
                continue
            if best is None or abs(d) < best[0]:
                heading = float(np.interp(s, centre.s, centre.heading))
                best = (abs(d), heading if d <= 0.0 else heading + np.pi)
        return None if best is None else best[1]

    def wrong_direction(self, xy, yaw: float, max_deg: float) -> bool:
        """The ego at ``xy`` heading ``yaw`` drives in a lane more than ``max_deg`` off its direction."""
        lane = self.lane_heading(xy)
        if lane is None:
            return False
        diff = abs(np.degrees(np.angle(np.exp(1j * (float(yaw) - lane)))))
        return bool(diff > max_deg)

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
