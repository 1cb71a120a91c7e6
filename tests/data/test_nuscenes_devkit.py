"""The devkit's detection evaluation on an export, the results format, and clear errors."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from nuscenes_world import make_world

from causalvad.data.nuscenes_convert import convert_nuscenes
from causalvad.data.nuscenes_export import export_samples
from causalvad.data.nuscenes_layout import NuScenesDataError
from causalvad.data.nuscenes_results import detection_results, detection_results_json
from causalvad.data.store import open_store


@pytest.fixture(scope="module")
def export_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc_eval") / "nusc"
    export_samples(make_world(scenes=2, frames=10), root, version="v1.0-mini", progress=False)
    return root


def _evaluate(nusc_root, results_path, out_dir):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(version="v1.0-mini", dataroot=str(nusc_root), verbose=False)
    evaluator = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(results_path), eval_set="export",
                              output_dir=str(out_dir), verbose=False)
    metrics, _ = evaluator.evaluate()
    return metrics.serialize()


def test_detection_eval_scores_gt_boxes_perfectly(export_root, tmp_path):
    convert_nuscenes(export_root, "v1.0-mini", tmp_path / "store", split="export", progress=False, images="copy")
    samples = list(open_store(tmp_path / "store", "export"))
    gt = [{"boxes": s.boxes, "scores": np.ones(len(s.boxes)), "labels": s.labels, "velocities": s.velocities} for s in samples]
    detection_results_json(gt, samples, tmp_path / "results.json")
    metrics = _evaluate(export_root, tmp_path / "results.json", tmp_path / "eval")
    assert set(metrics["mean_dist_aps"]) == {"car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian",
                                             "motorcycle", "bicycle", "traffic_cone", "barrier"}
    assert metrics["mean_ap"] == pytest.approx(1.0, abs=1e-6)
    assert metrics["nd_score"] == pytest.approx(1.0, abs=1e-3)
    # the score can fall: shifting every box 3 m sideways loses the 0.5, 1 and 2 m thresholds
    shifted = [dict(p, boxes=p["boxes"] + np.array([3.0, 0, 0, 0, 0, 0, 0])) for p in gt]
    detection_results_json(shifted, samples, tmp_path / "shifted.json")
    worse = _evaluate(export_root, tmp_path / "shifted.json", tmp_path / "eval2")
    assert worse["mean_ap"] == pytest.approx(0.25, abs=0.02)


def test_results_are_in_the_global_frame():
    class S:
        token = "t"
        ego_pose = np.array([10.0, 20.0, math.pi])  # heading -x: our x (right) points to global +y

    pred = {"boxes": np.array([[1.0, 0.0, 0.5, 2.0, 4.0, 1.5, math.pi / 2]]), "scores": np.array([0.9]),
            "labels": np.array([0]), "velocities": np.array([[0.0, 3.0]])}
    box = detection_results([pred], [S()])["results"]["t"][0]
    np.testing.assert_allclose(box["translation"], [10.0, 21.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(box["rotation"], [0.0, 0.0, 0.0, 1.0], atol=1e-12)  # global yaw pi
    np.testing.assert_allclose(box["velocity"], [-3.0, 0.0], atol=1e-12)
    assert box["size"] == [2.0, 4.0, 1.5] and box["detection_name"] == "car" and box["attribute_name"] == "vehicle.moving"
    empty = detection_results([{"boxes": np.zeros((0, 7)), "scores": [], "labels": []}], [S()])
    assert empty["results"] == {"t": []}
    with pytest.raises(ValueError, match="differ in length"):
        detection_results([dict(pred, scores=np.ones(2))], [S()])
    # the predictions file of `causalvad predict` (N frames x Q queries) gives the same boxes
    as_file = {"token": np.array(["x", "t"]), "det_boxes": np.stack([pred["boxes"] * 0, pred["boxes"]]),
               "det_scores": np.array([[0.1], [0.9]]), "det_labels": np.array([[1], [0]]),
               "det_velocities": np.stack([pred["velocities"] * 0, pred["velocities"]])}
    assert detection_results(as_file, [S()])["results"]["t"] == [box]
    with pytest.raises(ValueError, match="no frame with token 't'"):
        detection_results(dict(as_file, token=np.array(["x", "y"])), [S()])


@pytest.mark.parametrize("remove, expected", [
    ("", "nuScenes dataroot not found"),
    ("v1.0-mini", "nuScenes version folder 'v1.0-mini' not found"),
    ("maps/expansion/boston-seaport.json", "map expansion for 'boston-seaport' not found"),
    ("can_bus", "CAN bus expansion folder not found"),
])
def test_missing_parts_give_a_clear_error(export_root, tmp_path, remove, expected):
    root = tmp_path / "nusc"
    if remove:
        shutil.copytree(export_root, root)
        target = root / remove
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    with pytest.raises(NuScenesDataError) as info:
        convert_nuscenes(root, "v1.0-mini", tmp_path / "store", split="export", progress=False)
    message = str(info.value)
    assert expected in message and str(root) in message and "https://www.nuscenes.org" in message
    assert not (tmp_path / "store").exists()


def test_unknown_split_and_wrong_version_are_clear(export_root, tmp_path):
    with pytest.raises(ValueError, match="no scenes"):
        convert_nuscenes(export_root, "v1.0-mini", tmp_path / "s", split="mini_val", progress=False)
    with pytest.raises(ValueError, match="unknown split 'nope'"):
        convert_nuscenes(export_root, "v1.0-mini", tmp_path / "s", split="nope", progress=False)
    splits = json.loads((export_root / "v1.0-mini" / "splits.json").read_text())
    assert splits == {"export": ["scene-0061", "scene-0553"]}


def test_scene_names_follow_the_split_and_skip_scenes_without_can_bus():
    from causalvad.data.nuscenes_export import _scene_names

    assert _scene_names("v1.0-mini", "val", 3) == ["scene-0103", "scene-0916", "scene-0061"]
    assert _scene_names("v1.0-mini", "train", 2) == ["scene-0061", "scene-0553"]
    names = _scene_names("v1.0-trainval", "train", 700)
    assert "scene-0161" not in names and len(set(names)) == 700
    with pytest.raises(ValueError, match="use version v1.0-trainval"):
        _scene_names("v1.0-mini", "train", 11)


def test_export_reads_a_store_split(tmp_path):
    from causalvad.data.nuscenes_export import export_nuscenes
    from causalvad.data.store import StoreWriter

    world = make_world(scenes=1, frames=6)
    writer = StoreWriter(tmp_path / "store", "val", {"seed": 0}, num_shards=1)
    writer.write_shard(0, world)
    writer.finish()
    counts = export_nuscenes(tmp_path / "store", "val", tmp_path / "nusc", progress=False)
    assert counts["scenes"] == 1 and counts["samples"] == 6 and counts["scene_names"] == ["scene-0103"]
    assert (tmp_path / "nusc" / "can_bus" / "scene-0103_pose.json").exists()
    assert len(list((tmp_path / "nusc" / "samples" / "CAM_FRONT").iterdir())) == 6


def test_no_scene_with_can_bus_data_is_a_clear_error(export_root, tmp_path):
    root = tmp_path / "nusc"
    shutil.copytree(export_root, root)
    for f in (root / "can_bus").iterdir():
        f.unlink()
    with pytest.warns(UserWarning, match="skipped 2 scene"), pytest.raises(NuScenesDataError, match="none of the 2 scenes"):
        convert_nuscenes(root, "v1.0-mini", tmp_path / "store", split="export", progress=False)
    assert not (tmp_path / "store").exists()
