"""World samples -> nuScenes export -> the devkit opens it -> convert -> the same samples.

Tolerances (the export is exact up to float rounding, JPEG and the devkit's finite-difference
velocities): box centres 1 mm, sizes exact, yaw 1e-4 rad; velocities 1 mm/s (agents of the
hand-made world move at constant velocity, where the devkit's centred difference is exact);
agent futures 1 mm wherever the scene holds the future frame (the converted mask must equal the
original mask there and be False beyond the scene's end); map polylines matched one-to-one per
class, order- and direction-invariant, mean point distance <= 5 cm; ego history and future
1 mm; command equal; CAN bus 1e-6 (velocity included); camera JPEGs within 4 grey levels mean.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from nuscenes_world import make_world

from causalvad.data.nuscenes_convert import convert_nuscenes, open_lazy_store
from causalvad.data.nuscenes_export import export_samples
from causalvad.data.store import open_store

TOL_M = 1e-3


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("nuscenes")
    world = make_world(scenes=2, frames=12)
    counts = export_samples(world, root / "nusc", version="v1.0-mini", split="train", progress=False)
    return world, root, counts


@pytest.fixture(scope="module")
def converted(exported):
    world, root, _ = exported
    counts = convert_nuscenes(root / "nusc", "v1.0-mini", root / "store", split="export", progress=False, images="copy")
    return world, list(open_store(root / "store", "export")), counts


def _map_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance of each point to the other polyline's points, both ways (order-free)."""
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())


def _match_boxes(a, b):
    cost = np.linalg.norm(a.boxes[:, None, :2] - b.boxes[None, :, :2], axis=-1) + 100.0 * (a.labels[:, None] != b.labels[None])
    rows, cols = linear_sum_assignment(cost)
    return rows, cols, cost[rows, cols]


def test_devkit_opens_the_export(exported):
    from nuscenes.can_bus.can_bus_api import NuScenesCanBus
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.nuscenes import NuScenes

    world, root, counts = exported
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root / "nusc"), verbose=False)
    assert len(nusc.scene) == 2 and len(nusc.sample) == len(world)
    assert [s["name"] for s in nusc.scene] == ["scene-0061", "scene-0553"]  # mini_train names for split train
    nusc_map = NuScenesMap(dataroot=str(root / "nusc"), map_name="boston-seaport")
    assert len(nusc_map.lane_divider) >= 2 and len(nusc_map.road_segment) >= 2 and len(nusc_map.ped_crossing) == 2
    poses = NuScenesCanBus(dataroot=str(root / "nusc")).get_messages("scene-0061", "pose")
    assert len(poses) == 12 and set(poses[0]) == {"accel", "orientation", "pos", "rotation_rate", "utime", "vel"}
    sample = nusc.sample[3]
    assert set(sample["data"]) == {"CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                                   "CAM_BACK_RIGHT", "LIDAR_TOP"}
    # a devkit box seen from the ego through the devkit's own transforms: our (x right, y forward)
    # is the lidar frame, so the lidar-frame box centre equals the sample's box centre
    _, boxes, _ = nusc.get_sample_data(sample["data"]["LIDAR_TOP"])
    real = [b for b in boxes if nusc.get("sample_annotation", b.token)["num_lidar_pts"] > 0]
    centres = np.array([b.center[:2] for b in real])
    d = np.linalg.norm(centres[:, None] - world[3].boxes[None, :, :2], axis=-1)
    assert np.all(d.min(axis=1) < TOL_M) and len(real) == len(world[3].boxes)
    nearest = d.argmin(axis=1)
    yaws = np.array([b.orientation.yaw_pitch_roll[0] for b in real])
    yaw_err = np.abs(np.remainder(yaws - world[3].boxes[nearest, 6] + np.pi, 2 * np.pi) - np.pi)
    assert np.all(yaw_err < 1e-6)
    np.testing.assert_allclose([b.wlh for b in real], world[3].boxes[nearest, 3:6], atol=1e-9)
    # and through a camera's calibration: the devkit's camera-frame centre = inv(cam2ego) @ our centre
    from nuscenes.utils.geometry_utils import BoxVisibility

    _, cam_boxes, intrinsic = nusc.get_sample_data(sample["data"]["CAM_FRONT"], box_vis_level=BoxVisibility.NONE,
                                                   selected_anntokens=[b.token for b in real])
    np.testing.assert_allclose(intrinsic, world[3].intrinsics[0], atol=1e-9)
    ours = np.c_[world[3].boxes[nearest, :3], np.ones(len(real))] @ np.linalg.inv(world[3].cam2ego[0]).T
    np.testing.assert_allclose([b.center for b in cam_boxes], ours[:, :3], atol=TOL_M)


def test_convert_equals_the_original_samples(converted):
    world, back, counts = converted
    assert len(back) == len(world) and counts["skipped_scenes_without_can_bus"] == 0
    scene_first = {}
    for i, (a, b) in enumerate(zip(world, back)):
        where = f"frame {i} ({a.token})"
        first_a, first_b = scene_first.setdefault(b.scene, (a, b))
        # poses up to the scene's shift in the shared map
        np.testing.assert_allclose(b.ego_pose[:2] - first_b.ego_pose[:2], a.ego_pose[:2] - first_a.ego_pose[:2], atol=TOL_M, err_msg=where)
        assert abs(math.remainder(b.ego_pose[2] - a.ego_pose[2], 2 * math.pi)) < 1e-6, where
        assert b.timestamp == pytest.approx(a.timestamp - first_a.timestamp, abs=1e-6)
        # ego
        np.testing.assert_allclose(b.ego_history, a.ego_history, atol=TOL_M, err_msg=where)
        in_scene = np.array([i + 1 + k < len(world) and world[i + 1 + k].scene == a.scene for k in range(6)])
        np.testing.assert_array_equal(b.ego_future_mask, a.ego_future_mask & in_scene, err_msg=where)
        np.testing.assert_allclose(b.ego_future[b.ego_future_mask], a.ego_future[b.ego_future_mask], atol=TOL_M, err_msg=where)
        if b.ego_future_mask.all():
            assert b.command == a.command, where
        np.testing.assert_allclose(b.can_bus, a.can_bus, atol=1e-6, err_msg=where)
        # objects
        assert len(b.boxes) == len(a.boxes), where
        rows, cols, cost = _match_boxes(a, b)
        assert np.all(cost < TOL_M), where
        np.testing.assert_allclose(b.boxes[cols, 2:6], a.boxes[rows, 2:6], atol=1e-6, err_msg=where)
        yaw_err = np.abs(np.remainder(b.boxes[cols, 6] - a.boxes[rows, 6] + np.pi, 2 * np.pi) - np.pi)
        assert np.all(yaw_err < 1e-4), where
        np.testing.assert_allclose(b.velocities[cols], a.velocities[rows], atol=TOL_M, err_msg=where)
        mask_a, mask_b = a.agent_future_mask[rows], b.agent_future_mask[cols]
        np.testing.assert_array_equal(mask_b, mask_a & in_scene[None], err_msg=where)
        np.testing.assert_allclose(b.agent_future[cols][mask_b], a.agent_future[rows][mask_b], atol=TOL_M, err_msg=where)
        # map, per class, one-to-one
        for label in range(3):
            pa, pb = a.map_polylines[a.map_labels == label], b.map_polylines[b.map_labels == label]
            assert len(pa) == len(pb), f"{where}: class {label}: {len(pa)} polylines, converted {len(pb)}"
            if len(pa):
                cost = np.array([[_map_distance(x, y) for y in pb] for x in pa])
                r, c = linear_sum_assignment(cost)
                assert cost[r, c].max() < 0.05, f"{where}: class {label}: map distance {cost[r, c].max():.3f} m"
        # cameras
        assert b.images.shape == a.images.shape
        assert np.abs(b.images.astype(float) - a.images.astype(float)).mean() < 4.0
        np.testing.assert_allclose(b.intrinsics, a.intrinsics, atol=1e-9)
        np.testing.assert_allclose(b.cam2ego, a.cam2ego, atol=1e-9)


def test_lazy_images_read_the_jpegs(exported, tmp_path):
    world, root, _ = exported
    convert_nuscenes(root / "nusc", "v1.0-mini", tmp_path / "lazy", split="export", progress=False, images="lazy")
    from causalvad.data.store import Store

    raw = Store(tmp_path / "lazy", "export")  # the shards alone hold placeholders
    assert raw[0].images.shape == (6, 3, 0, 0)
    assert open_store(tmp_path / "lazy", "export")[4].images.shape == world[4].images.shape
    lazy = open_lazy_store(tmp_path / "lazy", "export")
    assert len(lazy) == len(world)
    assert lazy[4].images.shape == world[4].images.shape
    assert np.abs(lazy[4].images.astype(float) - world[4].images.astype(float)).mean() < 4.0
    index = json.loads((tmp_path / "lazy" / "export" / "images.json").read_text())
    assert len(index["paths"][lazy[4].token]) == 6
    assert lazy.split == "export" and lazy.scene_starts().sum() == 2  # a drop-in for the store
    assert all(s.images.shape[2:] == (8, 16) for s in lazy)
    # a second run resumes: the finished shard is kept and the image index stays complete
    again = convert_nuscenes(root / "nusc", "v1.0-mini", tmp_path / "lazy", split="export", progress=False, images="lazy")
    assert again["resumed_shards"] == 1 and again["samples"] == len(world)
    assert json.loads((tmp_path / "lazy" / "export" / "images.json").read_text()) == index


def test_scene_without_can_bus_is_skipped_and_counted(exported, tmp_path):
    import shutil

    world, root, _ = exported
    copy = tmp_path / "nusc"
    shutil.copytree(root / "nusc", copy)
    (copy / "can_bus" / "scene-0553_pose.json").unlink()
    with pytest.warns(UserWarning, match="scene-0553"):
        counts = convert_nuscenes(copy, "v1.0-mini", tmp_path / "store", split="export", progress=False)
    assert counts["skipped_scenes_without_can_bus"] == 1 and counts["samples"] == 12


def test_copy_resizes_images_and_scales_intrinsics(exported, tmp_path):
    from causalvad.data.nuscenes_convert import ConvertConfig

    world, root, _ = exported
    cfg = ConvertConfig(images="copy", image_size=(4, 8), scenes_per_shard=1)
    counts = convert_nuscenes(root / "nusc", "v1.0-mini", tmp_path / "small", split="export", progress=False, cfg=cfg)
    small = open_store(tmp_path / "small", "export")
    assert counts["samples"] == len(world) and small.manifest["num_shards"] == 2
    assert small[0].images.shape == (6, 3, 4, 8)
    np.testing.assert_allclose(small[0].intrinsics, world[0].intrinsics * np.array([[0.5], [0.5], [1.0]]), atol=1e-12)


def test_a_missing_camera_jpeg_is_found_at_convert_time(exported, tmp_path):
    """images='lazy' stores only paths: a deleted JPEG must stop the conversion (naming the file,
    its sample and camera) before any shard or image index is written."""
    import shutil

    world, root, _ = exported
    copy = tmp_path / "nusc"
    shutil.copytree(root / "nusc", copy)
    table = json.loads((copy / "v1.0-mini" / "sample_data.json").read_text())
    victim = next(sd for sd in table if sd["is_key_frame"] and sd["filename"].startswith("samples/CAM_BACK/"))
    (copy / victim["filename"]).unlink()
    out = tmp_path / "lazy"
    with pytest.raises(FileNotFoundError, match=r"1 camera JPEG\(s\) .* missing, first: .*" + victim["filename"].split("/")[-1]
                       + r" \(scene .*, sample " + victim["sample_token"] + r", CAM_BACK\)"):
        convert_nuscenes(copy, "v1.0-mini", out, split="export", progress=False, images="lazy")
    assert not (out / "export" / "images.json").exists()
    assert not (out / "export").exists() or not any((out / "export").glob("*.npz"))
    # images='copy' reads every JPEG anyway; the same tree with the file back converts
    shutil.copyfile(root / "nusc" / victim["filename"], copy / victim["filename"])
    counts = convert_nuscenes(copy, "v1.0-mini", out, split="export", progress=False, images="lazy")
    assert counts["samples"] == len(world)
