"""The main round trip: a smoke Causal Driving World -> nuScenes export -> the devkit -> convert.

What must come back, and how closely (the test: smoke seed 0, train split, 40 frames; the
same bounds held on seeds 1-6 for train, val and cf_cut_in):
- every box (count per frame, centre 1 mm, size, yaw 1e-6 rad) and every agent future step the
  scene holds (1 mm; the mask equals the world's mask cut at the scene's end);
- velocities: the devkit's box_velocity is a 0.5 s centred difference (one-sided at an
  agent's first or last annotation; NaN, which VAD makes 0, for an agent seen in one frame
  only) where the world takes a 0.1 s centred difference: apart from those lone agents the
  median error is <= 0.15 m/s, 90 % <= 0.7 m/s, all <= 2 m/s (one-sided differences on curves
  reach 1.5 m/s; smoke worlds of seeds 0-6 measured medians 0-0.12, p90 0-0.61, max 1.9);
- ego future 1 mm, command where the future is complete, CAN bus 1e-6 (velocity included);
  ego history 1 mm on frames with 4 earlier frames in the scene (before that the converter
  extrapolates, as VAD does);
- map, per class, as point sets (segmentation and order free): the distance from each point of
  either side to the other side's polylines, ignoring points within 0.25 m of the range edge
  (VAD cuts outlines 0.2 m inside; the world cuts at the edge) and pieces under 1 m (the world
  drops them): dividers <= 0.1 m (two 20-point chord approximations of a curved line); ped
  crossings <= 0.7 m (20 points around a rectangle cut its corners by up to 0.63 m,
  differently on the two sides); boundaries <= 0.6 m, mean <= 0.1 m
  (the export rebuilds the road polygon from the frames' 20-point curbs, whose chords cut
  junction corners);
- the 6 camera images within 6 grey levels mean (JPEG, quality 95, 4:4:4).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

# the devkit is an optional extra: without it these tests skip, visibly; our own modules import plainly
pytest.importorskip("nuscenes", reason="needs the nuscenes extra: pip install 'causalvad[nuscenes]'")

from causalvad.world import generate as world_generate  # noqa: E402

from causalvad.data.nuscenes_convert import convert_nuscenes  # noqa: E402
from causalvad.data.nuscenes_export import export_nuscenes  # noqa: E402
from causalvad.data.store import open_store  # noqa: E402
from causalvad.geometry import X_MAX, Y_MAX  # noqa: E402


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    from causalvad.world.config import world_preset

    root = tmp_path_factory.mktemp("smoke_nusc")
    world_generate.generate_world(root / "world", world_preset("smoke"), splits=["train"], progress=False, workers=1)
    export = export_nuscenes(root / "world", "train", root / "nusc", version="v1.0-mini", progress=False)
    convert = convert_nuscenes(root / "nusc", "v1.0-mini", root / "store", split="export", progress=False, images="copy")
    return list(open_store(root / "world", "train")), list(open_store(root / "store", "export")), export, convert, root


def _map_distances(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Distances of the kept points of each side to the other side's polylines (m)."""
    import shapely

    def kept(polylines):
        long_enough = [p for p in polylines if np.linalg.norm(np.diff(p, axis=0), axis=1).sum() >= 1.0]
        return long_enough

    pa, pb = kept(pa), kept(pb)
    if not pa and not pb:
        return np.zeros(0)
    if not pa or not pb:
        return np.array([np.inf])
    out = []
    for mine, other in ((pa, pb), (pb, pa)):
        lines = shapely.MultiLineString([p for p in other])
        points = np.concatenate(mine)
        inside = (np.abs(points[:, 0]) < X_MAX - 0.25) & (np.abs(points[:, 1]) < Y_MAX - 0.25)
        out += [lines.distance(shapely.Point(p)) for p in points[inside]]
    return np.array(out)


def test_the_devkit_opens_the_world_export(round_trip):
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.nuscenes import NuScenes

    world, _, export, _, root = round_trip
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root / "nusc"), verbose=False)
    assert len(nusc.sample) == len(world) == export["samples"]
    assert len(nusc.scene) == len({s.scene for s in world})
    nusc_map = NuScenesMap(dataroot=str(root / "nusc"), map_name="boston-seaport")
    assert len(nusc_map.lane_divider) > 0 and len(nusc_map.road_segment) > 0


def test_smoke_world_survives_the_round_trip(round_trip):
    from nuscenes.nuscenes import NuScenes

    world, back, _, convert, root = round_trip
    assert len(back) == len(world) and convert["skipped_scenes_without_can_bus"] == 0
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root / "nusc"), verbose=False)
    lone = sum(a["num_lidar_pts"] > 0 and not a["prev"] and not a["next"] for a in nusc.sample_annotation)
    zeroed = 0
    velocity_errors = []
    boundary = []
    position_in_scene = {}
    for i, (a, b) in enumerate(zip(world, back)):
        where = f"frame {i} ({a.token})"
        k = i - position_in_scene.setdefault(a.scene, i)
        in_scene = np.array([i + 1 + j < len(world) and world[i + 1 + j].scene == a.scene for j in range(6)])
        assert len(b.boxes) == len(a.boxes), where
        cost = np.linalg.norm(a.boxes[:, None, :2] - b.boxes[None, :, :2], axis=-1) + 100.0 * (a.labels[:, None] != b.labels[None])
        rows, cols = linear_sum_assignment(cost)
        assert np.all(cost[rows, cols] < 1e-3), where
        np.testing.assert_allclose(b.boxes[cols, 2:6], a.boxes[rows, 2:6], atol=1e-9, err_msg=where)
        assert np.all(np.abs(np.remainder(b.boxes[cols, 6] - a.boxes[rows, 6] + math.pi, 2 * math.pi) - math.pi) < 1e-6), where
        errors = np.linalg.norm(b.velocities[cols] - a.velocities[rows], axis=1)
        is_zeroed = (np.abs(b.velocities[cols]).sum(axis=1) == 0) & (np.linalg.norm(a.velocities[rows], axis=1) > 0.05)
        zeroed += int(is_zeroed.sum())
        velocity_errors += errors[~is_zeroed].tolist()
        mask = b.agent_future_mask[cols]
        np.testing.assert_array_equal(mask, a.agent_future_mask[rows] & in_scene[None], err_msg=where)
        np.testing.assert_allclose(b.agent_future[cols][mask], a.agent_future[rows][mask], atol=1e-3, err_msg=where)
        np.testing.assert_array_equal(b.ego_future_mask, a.ego_future_mask & in_scene, err_msg=where)
        np.testing.assert_allclose(b.ego_future[b.ego_future_mask], a.ego_future[b.ego_future_mask], atol=1e-3, err_msg=where)
        if k >= 4:
            np.testing.assert_allclose(b.ego_history, a.ego_history, atol=1e-3, err_msg=where)
        if b.ego_future_mask.all():
            assert b.command == a.command, where
        np.testing.assert_allclose(b.can_bus, a.can_bus, atol=1e-6, err_msg=where)
        for label, limit in ((0, 0.1), (1, 0.7), (2, 0.6)):
            d = _map_distances(a.map_polylines[a.map_labels == label], b.map_polylines[b.map_labels == label])
            if len(d):
                assert d.max() <= limit, f"{where}: map class {label}: max distance {d.max():.3f} m > {limit} m"
            if label == 2:
                boundary += d.tolist()
        assert np.abs(b.images.astype(float) - a.images.astype(float)).mean() < 6.0, where
        np.testing.assert_allclose(b.cam2ego, a.cam2ego, atol=1e-6, err_msg=where)
        np.testing.assert_allclose(b.intrinsics, a.intrinsics, atol=1e-9, err_msg=where)
    velocity_errors = np.array(velocity_errors)
    assert zeroed <= lone, f"{zeroed} converted velocities are 0 but only {lone} annotations are alone in their instance"
    assert np.median(velocity_errors) <= 0.15, np.median(velocity_errors)
    assert np.percentile(velocity_errors, 90) <= 0.7 and velocity_errors.max() <= 2.0, (np.percentile(velocity_errors, 90), velocity_errors.max())
    assert np.mean(boundary) <= 0.1


def test_detection_eval_on_the_world_export(round_trip, tmp_path):
    """GT boxes as predictions: AP 1 for every class the world shows, 0 for those it does not."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    from nuscenes.nuscenes import NuScenes

    from causalvad.data.nuscenes_results import detection_results_json
    from causalvad.geometry import DETECTION_CLASSES

    _, back, _, _, root = round_trip
    preds = [{"boxes": s.boxes, "scores": np.ones(len(s.boxes)), "labels": s.labels, "velocities": s.velocities} for s in back]
    detection_results_json(preds, back, tmp_path / "results.json")
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root / "nusc"), verbose=False)
    metrics, _ = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(tmp_path / "results.json"), eval_set="export",
                               output_dir=str(tmp_path / "eval"), verbose=False).evaluate()
    aps = metrics.serialize()["mean_dist_aps"]
    shown = {DETECTION_CLASSES[int(label)] for s in back for label in s.labels}
    assert shown and all(aps[c] == pytest.approx(1.0, abs=1e-6) for c in shown)
    assert all(aps[c] == 0.0 for c in set(aps) - shown)
