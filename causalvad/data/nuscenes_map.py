"""The map elements of one nuScenes key frame, as VAD's VectorizedLocalMap builds them.

A 30 m x 60 m patch at the lidar pose; dividers are road_divider and lane_divider lines cut to
the patch; ped crossings and the boundary are the outlines of the union of ped_crossing
polygons, resp. of road_segment and lane polygons, in the patch, cut to the patch shrunk by a
contour margin (0.2 m in ``ConvertConfig``), exteriors clockwise and holes counter-clockwise;
every piece resampled to 20 points evenly along its length. Labels: 0 divider, 1 ped crossing,
2 boundary (``causalvad.geometry.MAP_CLASSES``).
"""

from __future__ import annotations

import numpy as np

from causalvad.data.nuscenes_layout import BOUNDARY_LAYERS, DIVIDER_LAYERS, PED_CROSSING_LAYERS
from causalvad.geometry import MAP_POINTS, X_MAX, X_MIN, Y_MAX, Y_MIN, resample_polyline


class MapIndex:
    """Bounding boxes of a map's divider, crossing and road records, computed once with the
    devkit's ``get_bounds``, so a patch query tests only the records whose box meets the patch
    (the devkit's get_records_in_patch extracts every record's geometry on every call)."""

    LAYERS = DIVIDER_LAYERS + PED_CROSSING_LAYERS + BOUNDARY_LAYERS

    def __init__(self, nusc_map):
        self.nusc_map = nusc_map
        self.tokens, self.bounds = {}, {}
        for layer in self.LAYERS:
            records = getattr(nusc_map, layer)
            self.tokens[layer] = [r["token"] for r in records]
            self.bounds[layer] = np.array([nusc_map.get_bounds(layer, r["token"]) for r in records]).reshape(-1, 4)

    def records_in(self, box) -> dict:
        """{layer: tokens whose bounding box meets ``box`` = (x_min, y_min, x_max, y_max)}."""
        x1, y1, x2, y2 = box
        out = {}
        for layer in self.LAYERS:
            b = self.bounds[layer]
            hit = (b[:, 0] <= x2) & (b[:, 2] >= x1) & (b[:, 1] <= y2) & (b[:, 3] >= y1)
            out[layer] = [self.tokens[layer][i] for i in np.flatnonzero(hit)]
        return out


def map_elements(map_index: MapIndex, l2g: np.ndarray, contour_margin_m: float):
    """(M,20,2) polylines and (M,) labels in the lidar frame of pose ``l2g`` (4,4); ped crossings
    and the boundary cut to the patch shrunk by ``contour_margin_m`` (m)."""
    nusc_map = map_index.nusc_map
    from shapely import affinity  # heavy: shapely
    from shapely.geometry import Polygon, box  # heavy: shapely
    from shapely.ops import unary_union  # heavy: shapely

    g2l = np.linalg.inv(l2g)
    corners = np.array([[X_MIN, Y_MIN], [X_MAX, Y_MIN], [X_MAX, Y_MAX], [X_MIN, Y_MAX]])
    patch = Polygon(corners @ l2g[:2, :2].T + l2g[:2, 3])
    bounds = patch.bounds
    to_local = [g2l[0, 0], g2l[0, 1], g2l[1, 0], g2l[1, 1], g2l[0, 3], g2l[1, 3]]
    records = map_index.records_in(bounds)
    lines, labels = [], []
    for layer in DIVIDER_LAYERS:
        for token in records.get(layer, []):
            geom = nusc_map.extract_line(nusc_map.get(layer, token)["line_token"]).intersection(patch)
            for piece in _lines_of(affinity.affine_transform(geom, to_local)):
                lines.append(piece)
                labels.append(0)
    margin = contour_margin_m
    local_patch = box(X_MIN + margin, Y_MIN + margin, X_MAX - margin, Y_MAX - margin)
    for label, layers in ((1, PED_CROSSING_LAYERS), (2, BOUNDARY_LAYERS)):
        polygons = []
        for layer in layers:
            for token in records.get(layer, []):
                polygon = nusc_map.extract_polygon(nusc_map.get(layer, token)["polygon_token"])
                if not polygon.is_valid:
                    polygon = polygon.buffer(0)
                clipped = polygon.intersection(patch)
                if not clipped.is_empty:
                    polygons.append(affinity.affine_transform(clipped, to_local))
        if not polygons:
            continue
        union = unary_union(polygons)
        for piece in _outline_pieces(union, local_patch):
            lines.append(piece)
            labels.append(label)
    resampled = [_resample(piece) for piece in lines if piece.length > 1e-6]
    labels = [lab for lab, piece in zip(labels, lines) if piece.length > 1e-6]
    if not resampled:
        return np.zeros((0, MAP_POINTS, 2)), np.zeros(0, np.int64)
    return np.stack(resampled), np.array(labels, dtype=np.int64)


def _lines_of(geom) -> list:
    """LineStrings in a (multi)line or collection result."""
    if geom.is_empty:
        return []
    if geom.geom_type == "LineString":
        return [geom]
    if geom.geom_type == "LinearRing":
        from shapely.geometry import LineString  # heavy: shapely

        return [LineString(geom.coords)]
    if hasattr(geom, "geoms"):
        return [line for g in geom.geoms for line in _lines_of(g)]
    return []


def _outline_pieces(union, local_patch) -> list:
    """VAD's poly_geoms_to_instances: exteriors clockwise, holes counter-clockwise, cut to the patch,
    the pieces of one ring merged where they meet."""
    from shapely.geometry import LinearRing, LineString  # heavy: shapely
    from shapely.ops import linemerge  # heavy: shapely

    polygons = [g for g in getattr(union, "geoms", [union]) if g.geom_type == "Polygon"]
    pieces = []
    for polygon in polygons:
        exterior = LinearRing(polygon.exterior.coords)
        if exterior.is_ccw:
            exterior = LinearRing(list(exterior.coords)[::-1])
        rings = [exterior]
        for hole in polygon.interiors:
            ring = LinearRing(hole.coords)
            if not ring.is_ccw:
                ring = LinearRing(list(ring.coords)[::-1])
            rings.append(ring)
        for ring in rings:
            cut = LineString(ring.coords).intersection(local_patch)
            if cut.geom_type == "MultiLineString":
                cut = linemerge(cut)  # rejoin the ring's first and last piece, as VAD does
            pieces += _lines_of(cut)
    return pieces


def _resample(line) -> np.ndarray:
    """(20,2) points evenly spaced along ``line`` (VAD's fixed_num sampling)."""
    return resample_polyline(np.asarray(line.coords)[:, :2], num=MAP_POINTS)
