"""The vector map of a nuScenes export: each scene's map, and the map expansion JSON the devkit reads.

The store keeps no global map, so ``scene_map_from_samples`` rebuilds a scene's map from its
frames' cut polylines: dividers are merged across frames into lane_divider lines; ped crossings
become the minimum rotated rectangle of each cluster of crossing points (crosswalks are
rectangles); the road (road_segment polygons, whose union's outline is VAD's "boundary") is the
union over frames of the face of the perception rectangle, cut by that frame's boundary lines,
that holds the ego. ``MapWriter`` writes every scene's map, shifted to its place, as map
expansion v1.3 (nodes, lines, polygons and layer records).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from causalvad.data.nuscenes_layout import apply_2d, ego_to_global_ours, make_token
from causalvad.data.sample import DrivingSample
from causalvad.geometry import X_MAX, X_MIN, Y_MAX, Y_MIN
from causalvad.jsonfile import write_json


@dataclass
class SceneMap:
    """A scene's vector map in the scene's global frame (metres).

    dividers: list of (K,2) open lines; ped_crossings: list of (K,2) polygon exteriors;
    roads: list of shapely Polygons (their union's outline is the road boundary);
    lanes: list of shapely Polygons (optional; VAD unions them with the roads)."""

    dividers: list
    ped_crossings: list
    roads: list
    lanes: list


def scene_map_from_samples(frames: Sequence[DrivingSample], merge_tolerance_m: float = 0.3) -> SceneMap:
    """Rebuild a scene's global vector map from its frames' cut polylines (see the module doc); a
    divider point within ``merge_tolerance_m`` of a known divider continues that line."""
    from shapely.geometry import LineString, MultiPoint, Point, Polygon, box  # heavy: shapely
    from shapely.ops import polygonize, unary_union  # heavy: shapely

    dividers: list[np.ndarray] = []
    crossing_pieces = []
    road_faces = []
    rect = box(X_MIN, Y_MIN, X_MAX, Y_MAX)
    for f in frames:
        m = ego_to_global_ours(f.ego_pose)
        boundary_lines = []
        for line, label in zip(f.map_polylines, f.map_labels):
            line = np.asarray(line, dtype=np.float64)
            if label == 0:
                _merge_divider(dividers, apply_2d(m, line), merge_tolerance_m)
            elif label == 1:
                crossing_pieces.append(apply_2d(m, _extend_cut_ends(line)))
            else:
                boundary_lines.append(LineString(_extend_cut_ends(line)).intersection(rect))
        edges = unary_union([rect.exterior, *boundary_lines])
        ego = Point(0.0, 0.0)
        face = next((p for p in polygonize(edges) if p.buffer(1e-6).contains(ego)), None)
        if face is not None:
            road_faces.append(Polygon(apply_2d(m, np.asarray(face.exterior.coords)),
                                      [apply_2d(m, np.asarray(h.coords)) for h in face.interiors]))
    roads = []
    if road_faces:
        merged = unary_union([p.buffer(0) for p in road_faces]).simplify(0.01)
        roads = [g for g in getattr(merged, "geoms", [merged]) if g.area > 0]
    crossings = []
    clusters = []
    for piece in crossing_pieces:
        geom = LineString(piece) if len(piece) > 1 else Point(piece[0])
        hit = [c for c in clusters if c["geom"].distance(geom) < 1.0]
        points = [piece] + [p for c in hit for p in c["points"]]
        shape = unary_union([geom] + [c["geom"] for c in hit])
        clusters = [c for c in clusters if all(c is not h for h in hit)] + [{"geom": shape, "points": points}]
    for c in clusters:
        rectangle = MultiPoint(np.concatenate(c["points"])).minimum_rotated_rectangle
        if rectangle.geom_type == "Polygon":
            crossings.append(np.asarray(rectangle.exterior.coords)[:-1])
    return SceneMap(dividers=dividers, ped_crossings=crossings, roads=roads, lanes=[])


EDGE_BAND_M = 0.3  # a polyline end this close to the range edge was cut there (VAD cuts 0.2 m inside)


def _extend_cut_ends(line: np.ndarray, metres: float = 1.0) -> np.ndarray:
    """(K',2) the line (ego frame) with each end that lies on the range edge pushed ``metres``
    further along its end segment, so that what lay beyond the range is not closed off."""
    pts = np.asarray(line, dtype=np.float64)
    if len(pts) < 2 or np.allclose(pts[0], pts[-1]):
        return pts

    def on_edge(p):
        return (abs(p[0]) > X_MAX - EDGE_BAND_M) or (abs(p[1]) > Y_MAX - EDGE_BAND_M)

    def push(a, b):
        d = b - a
        n = np.linalg.norm(d)
        return b + d / n * metres if n > 1e-9 else b

    head = [push(pts[1], pts[0])] if on_edge(pts[0]) else []
    tail = [push(pts[-2], pts[-1])] if on_edge(pts[-1]) else []
    return np.concatenate([np.reshape(head, (-1, 2)), pts, np.reshape(tail, (-1, 2))])


def _merge_divider(dividers: list, piece: np.ndarray, tolerance: float):
    """Add a divider piece to the scene's divider lines, extending a line it continues."""
    from shapely.geometry import LineString  # heavy: shapely
    from shapely.ops import unary_union  # heavy: shapely

    line = LineString(piece)
    if line.length < 1e-6:
        return
    if dividers:
        known = unary_union([LineString(d) for d in dividers]).buffer(tolerance)
        rest = line.difference(known)
    else:
        rest = line
    near = 3.0 * tolerance
    for part in getattr(rest, "geoms", [rest]):
        if part.is_empty or part.length < 1e-3:
            continue
        pts = np.asarray(part.coords)
        for i, d in enumerate(dividers):
            if np.linalg.norm(pts[0] - d[-1]) < near:  # continues past the tail
                dividers[i] = np.concatenate([d, pts])
            elif np.linalg.norm(pts[-1] - d[0]) < near:  # leads into the head
                dividers[i] = np.concatenate([pts, d])
            elif np.linalg.norm(pts[0] - d[0]) < near:  # leaves the head backwards
                dividers[i] = np.concatenate([pts[::-1], d])
            elif np.linalg.norm(pts[-1] - d[-1]) < near:  # arrives at the tail backwards
                dividers[i] = np.concatenate([d, pts[::-1]])
            else:
                continue
            break
        else:
            if part.length >= 2.0 * tolerance:  # shorter loose bits are where a piece grazes another line
                dividers.append(pts)


class MapWriter:
    """Collects nodes, lines, polygons and layer records of the map expansion JSON (v1.3)."""

    LAYERS = ("polygon", "line", "node", "drivable_area", "road_segment", "road_block", "lane", "ped_crossing",
              "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider", "traffic_light", "lane_connector")

    def __init__(self):
        self.json = {name: [] for name in self.LAYERS}
        self.json["arcline_path_3"] = {}
        self.json["connectivity"] = {}
        self.count = 0
        self.max_xy = np.zeros(2)

    def _token(self, kind):
        self.count += 1
        return make_token("map", kind, self.count)

    def _nodes(self, points) -> list[str]:
        tokens = []
        for x, y in np.asarray(points, dtype=np.float64)[:, :2]:
            token = self._token("node")
            self.json["node"].append({"token": token, "x": float(x), "y": float(y)})
            self.max_xy = np.maximum(self.max_xy, [x, y])
            tokens.append(token)
        return tokens

    def _polygon(self, exterior, holes=()) -> str:
        token = self._token("polygon")
        ring = np.asarray(exterior)
        if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]  # nuScenes rings do not repeat their first node
        hole_records = []
        for h in holes:
            h = np.asarray(h)
            if len(h) > 1 and np.allclose(h[0], h[-1]):
                h = h[:-1]
            hole_records.append({"node_tokens": self._nodes(h)})
        self.json["polygon"].append({"token": token, "exterior_node_tokens": self._nodes(ring), "holes": hole_records})
        return token

    def _line(self, points) -> str:
        token = self._token("line")
        self.json["line"].append({"token": token, "node_tokens": self._nodes(points)})
        return token

    def add(self, scene_map: SceneMap, offset: np.ndarray):
        road_polygons = []
        for road in scene_map.roads:
            ext = np.asarray(road.exterior.coords)[:, :2] + offset
            holes = [np.asarray(h.coords)[:, :2] + offset for h in road.interiors]
            road_polygons.append(self._polygon(ext, holes))
        drivable = self._token("drivable_area")
        if road_polygons:  # the devkit bounds a drivable area by its polygons: never write an empty one
            self.json["drivable_area"].append({"token": drivable, "polygon_tokens": list(road_polygons)})
        for polygon_token in road_polygons:
            self.json["road_segment"].append({"token": self._token("road_segment"), "polygon_token": polygon_token,
                                              "is_intersection": False, "drivable_area_token": drivable})
        for lane in scene_map.lanes:
            polygon_token = self._polygon(np.asarray(lane.exterior.coords)[:, :2] + offset)
            self.json["lane"].append({"token": self._token("lane"), "polygon_token": polygon_token, "lane_type": "CAR",
                                      "from_edge_line_token": "", "to_edge_line_token": "",
                                      "left_lane_divider_segments": [], "right_lane_divider_segments": []})
        for crossing in scene_map.ped_crossings:
            polygon_token = self._polygon(np.asarray(crossing)[:, :2] + offset)
            self.json["ped_crossing"].append({"token": self._token("ped_crossing"), "polygon_token": polygon_token,
                                              "road_segment_token": ""})
        for divider in scene_map.dividers:
            line_token = self._line(np.asarray(divider)[:, :2] + offset)
            self.json["lane_divider"].append({"token": self._token("lane_divider"), "line_token": line_token,
                                              "lane_divider_segments": []})

    def write(self, path: Path, extent_x: float):
        edge = np.maximum(self.max_xy + 100.0, [extent_x, 0.0])
        self.json["canvas_edge"] = [float(edge[0]), float(edge[1])]
        self.json["version"] = "1.3"
        write_json(path, self.json, indent=None)
