"""Paired interventions: shared past, one variable changed, expert responses, determinism, resume, bad input."""

import json

import numpy as np
import pytest

from causalvad.cli import main
from causalvad.config import apply_overrides
from causalvad.data.store import StoreWriter, open_store
from causalvad.geometry import MAP_CLASSES
from causalvad.world.agents import CLASS, simulate_agents
from causalvad.world.config import world_preset
from causalvad.world.expert import simulate_expert
from causalvad.world.generate import generate_world
from causalvad.world.interventions import INTERVENTIONS
from causalvad.world.pairs import pairs_preset
from causalvad.cli.world import CAUSAL, SPURIOUS
from causalvad.world.pairs_store import generate_pairs
from causalvad.world.paths import Path as RoutePath

WORLD_KEYS = ("split", "road_type", "intersection", "crosswalk", "jaywalk", "decelerating", "weather", "density",
              "ego_inertia", "scene_cruise", "scene_jaywalk")
PAIR_KEYS = ("pair_id", "arm", "intervention", "intervention_kind", "expert_response")
PED_CROSSING = MAP_CLASSES.index("ped_crossing")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("world")
    cfg = apply_overrides(world_preset("smoke"), ["num_train=2", "samples_per_shard=2", "sensors=raster"])
    generate_world(root, cfg, splits=["train"], progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def pairs(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("pairs")
    summary = generate_pairs(world, out, pairs_preset("smoke"), workers=1, progress=False)
    return out, summary


def _arms(out, name):
    samples = list(open_store(out, name))
    return list(zip(samples[0::2], samples[1::2]))


def _matches(box, boxes):
    return bool(len(boxes)) and bool(np.isclose(boxes, box, rtol=0, atol=1e-9).all(axis=1).any())


def test_parser_names_match_the_interventions():
    assert set(CAUSAL) == {n for n, i in INTERVENTIONS.items() if i.kind == "causal"}
    assert set(SPURIOUS) == {n for n, i in INTERVENTIONS.items() if i.kind == "spurious"}


def test_every_intervention_is_a_store_of_validated_pairs(pairs):
    out, summary = pairs
    index = json.loads((out / "pairs.json").read_text())
    assert index == summary and list(index["interventions"]) == list(INTERVENTIONS)
    assert index["world_config"]["sensors"] == ["raster"] and index["config"]["pairs"] == 4
    for name, entry in index["interventions"].items():
        assert entry["kind"] == INTERVENTIONS[name].kind and entry["pairs"] == 4
        assert entry["attempts"] == 4 + sum(entry["dropped"].values()) and entry["onset_lead_s"] == 1.0
        assert ("floor_m" if entry["kind"] == "causal" else "tolerance_m") in entry
        arms = _arms(out, name)
        assert len(arms) == 4
        for pid, (f, i) in enumerate(arms):
            for s, arm in ((f, "factual"), (i, "intervened")):
                s.validate()
                assert s.token == f"{name}-{pid:05d}-{arm}" and s.scene == s.token
                assert all(k in s.context for k in WORLD_KEYS + PAIR_KEYS)
                assert (s.context["pair_id"], s.context["arm"], s.context["intervention"]) == (pid, arm, name)
                assert s.context["intervention_kind"] == entry["kind"] and s.context["split"] == name
            assert f.context["expert_response"] == i.context["expert_response"]


def test_arms_share_the_past_and_the_other_agents(pairs):
    out, _ = pairs
    for name in INTERVENTIONS:
        for f, i in _arms(out, name):
            for field in ("ego_pose", "ego_history", "ego_status", "can_bus"):
                assert np.array_equal(getattr(f, field), getattr(i, field)), (name, field)
            assert f.timestamp == i.timestamp
            if name == "lead_braking":
                continue
            # Every factual agent is in the intervened arm, same box and velocity (and, ahead of
            # the ego where no follower is, the same future).
            for b, v, fut in zip(f.boxes, f.velocities, f.agent_future):
                hits = np.flatnonzero(np.isclose(i.boxes, b, rtol=0, atol=1e-9).all(axis=1))
                assert len(hits) == 1, name
                assert np.allclose(i.velocities[hits[0]], v, rtol=0, atol=1e-9)
                if b[1] > 0:
                    assert np.allclose(i.agent_future[hits[0]], fut, rtol=0, atol=1e-9)


def test_one_variable_differs(pairs):
    out, _ = pairs
    added = {"jaywalker": {"pedestrian"}, "crosswalk_pedestrian": {"pedestrian"}, "cut_in": {"car"}, "crossing_traffic": {"car"},
             "cones_off_route": {"traffic_cone"}, "barriers_off_route": {"barrier"}, "sidewalk_pedestrians": {"pedestrian"},
             "parked_cars": {"car", "truck", "trailer"}}
    for name in INTERVENTIONS:
        for f, i in _arms(out, name):
            new = [j for j, b in enumerate(i.boxes) if not _matches(b, f.boxes)]
            if name in added:
                labels = {list(CLASS)[i.labels[j]] for j in new}
                assert len(new) >= 1 and labels <= added[name], (name, labels)
                if name in ("jaywalker", "crosswalk_pedestrian", "cut_in", "crossing_traffic"):
                    assert len(i.boxes) == len(f.boxes) + 1 and len(new) == 1
            elif name == "lead_braking":  # the same agents; only the lead's box moved, and it is slower
                assert len(i.boxes) == len(f.boxes) and len(new) == 1
                j = new[0]
                k = int(np.argmin(np.linalg.norm(f.boxes[:, :2] - i.boxes[j, :2], axis=1)))
                assert np.linalg.norm(i.velocities[j]) < np.linalg.norm(f.velocities[k]) - 0.5  # braking is visible
            else:
                assert np.array_equal(f.boxes, i.boxes) and not new
            if name == "cut_in":  # moving across into the ego lane (from the right: x decreasing)
                assert i.velocities[new[0], 0] < -0.1
            if name == "crosswalk_paint":
                assert (i.map_labels == PED_CROSSING).sum() > (f.map_labels == PED_CROSSING).sum() == 0
                assert all(_matches(p.ravel(), i.map_polylines.reshape(len(i.map_polylines), -1)) for p in f.map_polylines)
                assert i.context["crosswalk"] and not f.context["crosswalk"]
            elif name == "empty_junction":
                assert i.context["intersection"] and not f.context["intersection"]
                assert i.context["road_type"] in ("intersection", "t_junction") and f.context["road_type"] == "straight"
            elif name == "weather":
                assert abs(i.context["weather"] - f.context["weather"]) >= 0.3 - 1e-9
                assert not np.array_equal(i.raster, f.raster)
            else:
                assert np.array_equal(f.map_polylines, i.map_polylines)
            if name != "weather":
                # One sensor seed and content-independent noise: the rasters agree away from the change.
                assert (f.raster == i.raster).mean() > 0.9, name


def test_expert_responds_to_causes_only(pairs):
    out, summary = pairs
    for name, entry in summary["interventions"].items():
        for f, i in _arms(out, name):
            response = float(np.linalg.norm(f.ego_future - i.ego_future, axis=-1).max())
            assert np.isclose(f.context["expert_response"], response, atol=1e-6)
            if entry["kind"] == "causal":
                assert response >= entry["floor_m"] == 0.5, name
            else:
                assert response < 0.01, name


def test_replaying_the_expert_is_a_fixed_point_and_copies_the_past():
    route = RoutePath(np.array([[0.0, 0.0], [0.0, 300.0]]))
    steps, dt = 60, 0.1
    agents = simulate_agents([], steps, dt)
    ego = simulate_expert(route, agents, steps, dt, cruise=10.0, v0=6.0, s0=20.0)
    again = simulate_expert(route, agents, steps, dt, cruise=10.0, v0=6.0, s0=20.0, replay=ego, replay_steps=25)
    for name in ("xy", "yaw", "speed", "accel", "yaw_rate"):
        assert np.array_equal(getattr(again, name), getattr(ego, name)), name
    slow = simulate_expert(route, agents, steps, dt, cruise=4.0, v0=6.0, s0=20.0, replay=ego, replay_steps=25)
    assert np.array_equal(slow.speed[:26], ego.speed[:26]) and np.array_equal(slow.accel[:25], ego.accel[:25])
    assert slow.speed[-1] < ego.speed[-1] - 1.0  # the expert drives from the replayed state on
    with pytest.raises(ValueError, match="replay_steps"):
        simulate_expert(route, agents, steps, dt, cruise=10.0, v0=6.0, replay=ego, replay_steps=steps)


def test_same_seed_same_bytes_and_resume_rewrites_a_deleted_shard(world, pairs, tmp_path, monkeypatch):
    from causalvad.world import pairs_store

    out, _ = pairs
    names = ["jaywalker", "weather"]
    generate_pairs(world, tmp_path, pairs_preset("smoke"), interventions=names, workers=1, progress=False)
    shards = [f"{n}/shard-{k:05d}.npz" for n in names for k in (0, 1)]
    for rel in shards:
        assert (tmp_path / rel).read_bytes() == (out / rel).read_bytes(), rel
    (tmp_path / "jaywalker" / "shard-00001.npz").unlink()
    calls = []
    real = pairs_store.generate_shard
    monkeypatch.setattr(pairs_store, "generate_shard", lambda *a: calls.append(a[2:4]) or real(*a))
    summary = generate_pairs(world, tmp_path, pairs_preset("smoke"), interventions=names, workers=1, progress=False)
    assert calls == [("jaywalker", 1)]  # the finished shards were skipped
    assert (tmp_path / "jaywalker" / "shard-00001.npz").read_bytes() == (out / "jaywalker" / "shard-00001.npz").read_bytes()
    assert summary["interventions"]["jaywalker"] == json.loads((out / "pairs.json").read_text())["interventions"]["jaywalker"]
    other = generate_pairs(world, tmp_path / "seed1", apply_overrides(pairs_preset("smoke"), ["seed=1"]), interventions=["jaywalker"],
                           workers=1, progress=False)
    assert other["seed"] == 1
    assert (tmp_path / "seed1" / "jaywalker" / "shard-00000.npz").read_bytes() != (out / "jaywalker" / "shard-00000.npz").read_bytes()


def test_bad_input_names_the_path_or_the_valid_names(world, tmp_path, capsys):
    assert main(["interventions", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "p"), "--preset", "smoke"]) == 1
    assert str(tmp_path / "nowhere") in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["interventions", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "p"), "--preset", "smoke"]) == 1
    err = capsys.readouterr().err
    assert "not a world store" in err and str(tmp_path / "empty" / "train" / "manifest.json") in err
    # A store that is not a world (e.g. a hand-made or converted one).
    writer = StoreWriter(tmp_path / "other", "train", {"generator": "nuscenes"}, num_shards=1)
    writer.write_shard(0, list(open_store(world, "train"))[:1])
    writer.finish()
    assert main(["interventions", "--data", str(tmp_path / "other"), "--out", str(tmp_path / "p"), "--preset", "smoke"]) == 1
    err = capsys.readouterr().err
    assert "meta.generator" in err and str(tmp_path / "other" / "train" / "manifest.json") in err
    assert main(["interventions", "--data", str(world), "--out", str(tmp_path / "p"), "--interventions", "jaywalker,unicorn"]) == 1
    err = capsys.readouterr().err
    assert "'unicorn'" in err and all(n in err for n in INTERVENTIONS)
    assert main(["interventions", "--data", str(world), "--out", str(tmp_path / "p"), "onset_lead_s=5"]) == 1
    assert "onset_lead_s" in capsys.readouterr().err
