"""Generating the world into a store: contract, determinism, resume, scenes, bad input, plot."""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
import shapely

from causalvad.config import ConfigError, apply_overrides
from causalvad.data.store import StoreError, list_splits, open_store
from causalvad.geometry import box_corners, command_from_future
from causalvad.world import generate as gen
from causalvad.world.config import SPLITS, world_preset
from causalvad.world.expert import EGO_CENTRE_AHEAD, EGO_LENGTH, EGO_WIDTH
from causalvad.world.generate import generate_world
from causalvad.world.stats import format_world_stats, world_stats

CONTEXT_KEYS = ("road_type", "split", "intersection", "crosswalk", "construction", "lead_braking", "cut_in",
                "jaywalk", "decelerating", "weather", "density", "ego_inertia", "straight_bias",
                "intersection_decel", "co_occurrence", "map_inertia")


@pytest.fixture(scope="module")
def smoke_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("world") / "smoke"
    counts = generate_world(root, world_preset("smoke"), progress=False)
    return root, counts


def _tiny(seed=0, **over):
    cfg = apply_overrides(world_preset("smoke"), [f"seed={seed}", "num_train=24", "num_cf=8", "samples_per_shard=8"]
                          + [f"{k}={v}" for k, v in over.items()])
    return cfg


def test_smoke_store_has_every_split_and_valid_samples(smoke_store):
    root, counts = smoke_store
    assert list(counts) == list(SPLITS)
    assert counts["train"] == 40 and counts["val"] == 10 and all(counts[s] == 10 for s in SPLITS[2:])
    assert sorted(list_splits(root)) == sorted(SPLITS)
    for split in SPLITS:
        store = open_store(root, split)
        assert len(store) == counts[split]
        for s in store:
            s.validate()
            assert s.raster is not None and s.raster.shape == (3, 100, 100)
            assert s.images is not None and s.images.shape == (6, 3, 64, 176)
            assert s.command == command_from_future(s.ego_future, s.ego_future_mask)
            for key in CONTEXT_KEYS:
                assert key in s.context, key
            assert s.context["split"] == split
            assert len(s.map_polylines) > 0 and s.map_polylines.shape[1:] == (20, 2)
            assert (np.abs(s.map_polylines[..., 0]) <= 15 + 1e-6).all() and (np.abs(s.map_polylines[..., 1]) <= 30 + 1e-6).all()


def test_scenes_are_consecutive_frames_at_2hz(smoke_store):
    root, _ = smoke_store
    store = open_store(root, "train")
    samples = list(store)
    scenes = [s.scene for s in samples]
    # Scenes are contiguous blocks of at most 20 frames.
    blocks = [scenes[0]]
    for name in scenes[1:]:
        if name != blocks[-1]:
            assert name not in blocks
            blocks.append(name)
    assert all(scenes.count(b) <= 20 for b in blocks)
    for a, b in zip(samples, samples[1:]):
        if a.scene != b.scene:
            assert b.timestamp == 0.0 and np.allclose(b.can_bus[0:3], 0.0) and b.can_bus[17] == 0.0
            continue
        assert np.isclose(b.timestamp - a.timestamp, 0.5)
        # The next key frame's pose is where this frame's future said the ego would be at +0.5 s.
        fwd = np.array([np.cos(a.ego_pose[2]), np.sin(a.ego_pose[2])])
        right = np.array([np.sin(a.ego_pose[2]), -np.cos(a.ego_pose[2])])
        predicted = a.ego_pose[:2] + a.ego_future[0, 0] * right + a.ego_future[0, 1] * fwd
        assert np.allclose(predicted, b.ego_pose[:2], atol=1e-6)
        assert np.allclose(b.can_bus[0:2], b.ego_pose[:2] - a.ego_pose[:2])
        # History: this frame is the next frame's last history point.
        assert np.allclose(b.ego_history[-1], _to_frame(b, a.ego_pose[:2]), atol=1e-6)
    # Ego status: speed along +y, positions 0.5 s apart.
    s = samples[0]
    assert s.ego_status[0] == 0.0 and s.ego_status[1] >= 0.0
    assert np.isclose(s.can_bus[13], s.ego_status[1]) and np.isclose(np.linalg.norm(s.can_bus[3:7]), 1.0)


def _to_frame(sample, xy):
    yaw = sample.ego_pose[2]
    rel = xy - sample.ego_pose[:2]
    return np.array([rel @ [np.sin(yaw), -np.cos(yaw)], rel @ [np.cos(yaw), np.sin(yaw)]])


def test_boxes_follow_the_yaw_convention(smoke_store):
    root, _ = smoke_store
    # Agents move along their heading: velocity direction matches yaw for moving vehicles.
    checked = 0
    for split in ("train", "cf_cut_in"):
        for s in open_store(root, split):
            speed = np.linalg.norm(s.velocities, axis=1)
            moving = (speed > 3.0) & np.isin(s.labels, [0, 1, 3, 4])
            for box, vel in zip(s.boxes[moving], s.velocities[moving]):
                assert abs(np.angle(np.exp(1j * (np.arctan2(vel[1], vel[0]) - box[6])))) < 0.35
                checked += 1
    assert checked > 20


def test_expert_future_never_collides(smoke_store):
    """Polygon check (shapely) of the ego box along its future vs every agent's future box."""
    root, _ = smoke_store
    for split in SPLITS:
        for s in open_store(root, split):
            path = np.concatenate([np.zeros((1, 2)), s.ego_future])
            step = np.diff(path, axis=0)
            heading = np.arctan2(step[:, 1], step[:, 0])
            for k in range(len(heading)):  # standing still: keep the last heading
                if np.linalg.norm(step[k]) < 0.05:
                    heading[k] = heading[k - 1] if k else np.pi / 2
            centre = s.ego_future + EGO_CENTRE_AHEAD * np.stack([np.cos(heading), np.sin(heading)], axis=1)
            ego = shapely.polygons(box_corners(centre, heading, EGO_WIDTH, EGO_LENGTH))
            for box, fut, yaw, mask in zip(s.boxes, s.agent_future, s.agent_future_yaw, s.agent_future_mask):
                agents = shapely.polygons(box_corners(fut, yaw, box[3], box[4]))
                assert not np.any(shapely.intersects(ego, agents) & mask), (s.token, box)


def test_same_seed_byte_identical_different_seed_differs(tmp_path):
    splits = ["train", "cf_cut_in"]
    generate_world(tmp_path / "a", _tiny(seed=3), splits=splits, progress=False, workers=2)
    generate_world(tmp_path / "b", _tiny(seed=3), splits=splits, progress=False, workers=1)
    generate_world(tmp_path / "c", _tiny(seed=4), splits=splits, progress=False, workers=1)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) == 2 * 1 + 3 + 1  # two manifests, 3 train shards, 1 cf shard
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    shards = [rel for rel in files if rel.suffix == ".npz"]
    assert all((tmp_path / "a" / rel).read_bytes() != (tmp_path / "c" / rel).read_bytes() for rel in shards)


def test_resume_keeps_finished_shards(tmp_path, monkeypatch):
    cfg = _tiny(seed=5)
    real = gen.generate_shard

    def interrupted(cfg_, split, shard, n):
        if shard == 2:
            raise KeyboardInterrupt
        return real(cfg_, split, shard, n)

    monkeypatch.setattr(gen, "generate_shard", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate_world(tmp_path / "w", cfg, splits=["train"], progress=False, workers=1)
    monkeypatch.setattr(gen, "generate_shard", real)
    split_dir = tmp_path / "w" / "train"
    with pytest.raises(StoreError, match="incomplete"):
        open_store(tmp_path / "w", "train")
    done = {p.name: p.stat().st_mtime_ns for p in split_dir.glob("shard-*.npz")}
    assert sorted(done) == ["shard-00000.npz", "shard-00001.npz"]
    calls = []

    def counting(cfg_, split, shard, n):
        calls.append(shard)
        return real(cfg_, split, shard, n)

    monkeypatch.setattr(gen, "generate_shard", counting)
    generate_world(tmp_path / "w", cfg, splits=["train"], progress=False, workers=1)
    assert calls == [2]
    assert {p: (split_dir / p).stat().st_mtime_ns for p in done} == done
    # The resumed split equals an uninterrupted generation.
    monkeypatch.setattr(gen, "generate_shard", real)
    generate_world(tmp_path / "fresh", cfg, splits=["train"], progress=False, workers=1)
    for p in sorted(split_dir.iterdir()):
        assert p.read_bytes() == (tmp_path / "fresh" / "train" / p.name).read_bytes(), p.name


def test_bad_input_gives_clear_errors(tmp_path):
    cfg = _tiny()
    with pytest.raises(ConfigError, match="unknown split 'cf_nothing'; valid splits: train, val"):
        generate_world(tmp_path / "x", cfg, splits=["cf_nothing"], progress=False)
    with pytest.raises(ConfigError, match="zero samples requested.*num_val"):
        generate_world(tmp_path / "x", apply_overrides(cfg, ["num_val=0"]), splits=["val"], progress=False)
    with pytest.raises(ConfigError, match="co_occurrence"):
        generate_world(tmp_path / "x", apply_overrides(cfg, ["co_occurrence=-0.1"]), splits=["train"], progress=False)


def test_a_file_in_place_of_the_store_folder_is_named(tmp_path):
    """The root-proof unwritable case: no permission bit stops root, a file in the way does."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(StoreError, match=r"cannot create store folder .*a_file"):
        generate_world(blocker / "store", _tiny(), splits=["train"], progress=False)
    assert blocker.read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permission bits; "
                    "test_a_file_in_place_of_the_store_folder_is_named covers the case there")
def test_unwritable_store_folder_is_named(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(StoreError, match="locked"):
            generate_world(locked / "store", _tiny(), splits=["train"], progress=False)
    finally:
        locked.chmod(0o700)
    assert list(locked.iterdir()) == []


def test_world_stats_table(smoke_store):
    root, _ = smoke_store
    stats = world_stats(root)
    assert list(stats) == list(SPLITS)
    assert stats["train"]["samples"] == 40
    # Counterfactual suites carry their cause in every scene.
    assert stats["cf_cones_alone"]["scene_p_cones_given_no_barriers"] == 1.0
    assert stats["cf_empty_intersection"]["straight"] == 1.0
    table = format_world_stats(stats)
    assert "p_decel_given_intersection" in table and "cf_cut_in" in table
    with pytest.raises(StoreError, match="no store split"):
        world_stats(root / "nowhere")


def test_manifest_records_the_generator_config(smoke_store):
    root, _ = smoke_store
    manifest = json.loads((Path(root) / "train" / "manifest.json").read_text())
    assert manifest["meta"]["seed"] == 0 and manifest["meta"]["config"]["straight_bias"] == 1.0


def test_plot_sample_writes_png(smoke_store, tmp_path):
    from causalvad.viz.sample_plot import plot_sample

    root, _ = smoke_store
    store = open_store(root, "cf_jaywalk")
    out = plot_sample(store[3], tmp_path / "sample.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    raster_only = store[3].replace(images=None, intrinsics=None, cam2ego=None)
    assert plot_sample(raster_only, tmp_path / "raster.png").stat().st_size > 1000


def test_every_context_key_is_documented(smoke_store):
    import causalvad.world.frames as frames

    root, _ = smoke_store
    doc = frames.__doc__
    keys = set().union(*(s.context.keys() for split in SPLITS for s in open_store(root, split)))
    missing = [k for k in sorted(keys) if k not in doc]
    assert not missing, missing


def test_world_stats_arithmetic_on_a_hand_made_store(tmp_path):
    """Four frames in two scenes (A: f0 f1, B: f2 f3) with hand-set commands, contexts, futures and
    labels; every expected number below is counted by hand from this table."""
    import dataclasses

    from sample_factory import make_sample

    from causalvad.data.store import StoreWriter

    contexts = [
        {"intersection": True, "decelerating": True, "maneuver": "straight", "road_type": "intersection",
         "crosswalk": True, "pedestrian": True, "lead_braking": True, "speed_change": 2.0,
         "scene_crosswalk": True, "scene_pedestrians": True, "scene_lead_braking": True, "scene_cones": True},
        {"intersection": False, "decelerating": False, "maneuver": "straight", "road_type": "straight",
         "crosswalk": True, "speed_change": -1.0, "speed": 5.0, "min_future_speed": 3.5},
        {"intersection": True, "decelerating": True, "maneuver": "left", "road_type": "straight",
         "cones": True, "barriers": True, "speed_change": 0.5, "scene_barriers": True},
        {"intersection": False, "decelerating": True, "maneuver": "right", "road_type": "straight",
         "cones": True, "speed_change": 0.0},
    ]
    commands = [2, 2, 1, 0]                                     # straight, straight, left, right
    last_points = [(0.0, 12.0), (3.0, 16.0), (0.0, 12.0), (0.0, 6.0)]  # 3 s ahead; ego_status vy = 4
    labels = [[0, 0, 1], [0], [8, 8], [0, 9]]                   # car x4, truck, pedestrian x2, cone
    samples = []
    for i in range(4):
        base = make_sample(i, n_boxes=len(labels[i]), speed=4.0, scene="A" if i < 2 else "B")
        future = np.outer(np.arange(1, 7) / 6, last_points[i])
        samples.append(dataclasses.replace(base, command=commands[i], context=contexts[i], ego_future=future,
                                           labels=np.array(labels[i], dtype=np.int64)))
    writer = StoreWriter(tmp_path, "train", {"test": True}, num_shards=2)
    writer.write_shard(0, samples[:2])
    writer.write_shard(1, samples[2:])
    writer.finish()

    s = world_stats(tmp_path)["train"]
    expected = {
        "samples": 4, "scenes": 2, "straight": 0.5, "left": 0.25, "right": 0.25,
        "p_decel_given_intersection": 1.0,            # f0, f2 both decelerate
        "p_decel_given_no_intersection": 0.5,         # f1 no, f3 yes
        "p_decel_straight_given_intersection": 1.0,   # straight route and command: f0
        "p_decel_straight_given_no_intersection": 0.0,  # f1
        "p_brake_event_given_intersection": 0.5,      # f0 of f0, f2
        "p_brake_event_given_no_intersection": 0.0,
        "p_ped_given_crosswalk": 0.5, "p_ped_given_no_crosswalk": 0.0,  # crosswalk at f0, f1; ped at f0
        "scene_p_ped_given_crosswalk": 1.0, "scene_p_ped_given_no_crosswalk": 0.0,  # scenes read at f0, f2
        "p_cones_given_barriers": 1.0, "p_cones_given_no_barriers": 1 / 3,  # cones at f2, f3; barriers f2
        "scene_p_cones_given_barriers": 0.0, "scene_p_cones_given_no_barriers": 1.0,
        "lead_braking_rate": 0.25, "cut_in_rate": 0.0, "decel_rate": 0.75,
        "mean_abs_speed_change": (2.0 + 1.0 + 0.5 + 0.0) / 4,
        "p_speed_change_midblock": 1.0,               # only f1 is midblock; 5.0 - 3.5 > 1 m/s
        "cv_error_3s": (0.0 + 5.0 + 0.0 + 6.0) / 4,   # |(3,16) - (0,12)| = 5, |(0,6) - (0,12)| = 6
        "intersection_rate": 0.5, "crosswalk_rate": 0.5, "pedestrian_rate": 0.25, "barriers_rate": 0.25,
        "cones_rate": 0.5, "scene_junction_rate": 0.5, "scene_brake_event_rate": 0.5,
        "scene_p_brake_event_given_junction": 1.0, "scene_p_brake_event_given_no_junction": 0.0,
        "boxes_per_frame": 2.0, "boxes_car": 1.0, "boxes_truck": 0.25, "boxes_pedestrian": 0.5,
        "boxes_traffic_cone": 0.25, "boxes_bus": 0.0,
    }
    for key, value in expected.items():
        assert s[key] == pytest.approx(value, abs=1e-12), key


def test_the_agent_cause_share_of_braking_by_hand():
    """Decelerating frames 0-2: a braking lead, nothing, a crossing pedestrian; frame 3 has a cut-in
    but does not decelerate: 2 of the 3 decelerating frames have an agent cause."""
    from causalvad.world.stats import split_stats

    flags = [{"decelerating": True, "lead_braking": True}, {"decelerating": True},
             {"decelerating": True, "crossing_pedestrian": True}, {"decelerating": False, "cut_in": True}]
    data = {"context": flags, "command": np.full(4, 2), "scene": ["a"] * 4, "labels": np.zeros(0, np.int64),
            "ego_status": np.zeros((4, 5)), "ego_future": np.zeros((4, 6, 2))}
    assert split_stats(data)["p_agent_cause_given_decel"] == pytest.approx(2 / 3)


def test_world_samples_carry_each_agents_past():
    """agent_history (N,4,2): each box's positions at -2.0 ... -0.5 s in the key frame's ego frame;
    the last of them lies about one half-second step behind the box along its velocity."""
    from causalvad.world.config import world_preset
    from causalvad.world.generate import generate_shard

    samples = generate_shard(world_preset("smoke"), "val", 0, 4)
    checked = 0
    for s in samples:
        assert s.agent_history is not None and s.agent_history.shape == (len(s.boxes), 4, 2)
        for j in range(len(s.boxes)):
            expected = s.boxes[j, :2] - 0.5 * s.velocities[j]
            assert np.linalg.norm(s.agent_history[j, -1] - expected) < 0.5, (s.token, j)
            checked += 1
    assert checked > 0


def test_generate_takes_its_processes_from_omp_num_threads(tmp_path, monkeypatch):
    """With OMP_NUM_THREADS=1 (how several jobs share a machine) generation opens no process pool."""
    from causalvad.world import generate as gen
    from causalvad.world.config import world_preset

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setattr(gen.mp, "get_context", lambda *a: pytest.fail("opened a process pool with OMP_NUM_THREADS=1"))
    cfg = dataclasses.replace(world_preset("smoke"), num_train=2, num_val=2, samples_per_shard=1, sensors=("raster",))
    counts = gen.generate_world(tmp_path / "w", cfg, splits=["train", "val"], progress=False)
    assert counts == {"train": 2, "val": 2}
