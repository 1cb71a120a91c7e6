"""The oracle world (decorrelated=true): default marginals kept, confounding correlations gone.

Latent-level checks draw a few thousand scenes' latents (no simulation). Rates are compared
with a binomial tolerance of 4 standard errors of the difference of two shares,
sqrt(p (1 - p) (1/n_a + 1/n_b)) with p the pooled share; the draws are seeded, so the tests
are deterministic (4 SE only says how tight they are).
"""

import json

import numpy as np
import pytest

from causalvad import cli
from causalvad.config import ConfigError, apply_overrides
from causalvad.data.store import StoreError, _pack, open_store
from causalvad.world.config import WorldConfig, world_preset
from causalvad.world.generate import _meta_config, generate_shard, generate_world
from causalvad.world.oracle import FAMILIES, decorrelated_latents, latent_rates
from causalvad.world.latents import draw_latents

N = 3000  # scenes per world: 4 SE of a 0.3 share is ~0.047 at this size


def _draws(fn, seed, n=N, split="train"):
    rng = np.random.default_rng(seed)
    return [fn(rng, WorldConfig(), split, 10) for _ in range(n)]


@pytest.fixture(scope="module")
def rates():
    default, oracle = _draws(draw_latents, 11), _draws(decorrelated_latents, 12)
    return latent_rates(default), latent_rates(oracle), default, oracle


def _tol(p_a, n_a, p_b, n_b, k=4.0):
    p = (p_a * n_a + p_b * n_b) / (n_a + n_b)
    return k * np.sqrt(max(p * (1 - p), 1e-4) * (1 / n_a + 1 / n_b))


def _cond_n(latents, cond):
    return sum(1 for x in latents if cond(x))


def test_each_family_comes_from_its_own_default_draw():
    # Exact: the oracle scene's families are the families of six consecutive default draws.
    for seed in range(40):
        oracle = decorrelated_latents(np.random.default_rng(seed), WorldConfig(), "train", 12)
        rng = np.random.default_rng(seed)
        road, brake, peds, barriers, cones, cut = (draw_latents(rng, WorldConfig(), "train", 12) for _ in FAMILIES)
        for key in ("road_type", "maneuver", "arms", "midblock_crosswalk", "density", "weather", "cruise", "equilibrium_start"):
            assert getattr(oracle, key) == getattr(road, key), key
        assert (oracle.lead_braking or oracle.crossing_traffic) == (brake.lead_braking or brake.crossing_traffic)
        assert oracle.crossing_traffic == (brake.crossing_traffic and road.road_type in ("intersection", "t_junction"))
        assert oracle.event_at_junction == oracle.crossing_traffic
        assert (oracle.pedestrians, oracle.jaywalk) == (peds.pedestrians, peds.jaywalk)
        assert (oracle.barriers, oracle.construction_vehicle, oracle.cones, oracle.cut_in) == (
            barriers.barriers, barriers.construction_vehicle, cones.cones, cut.cut_in)
        assert oracle.coupled is False and oracle.num_frames == 12


@pytest.mark.parametrize("key", ["turn", "junction", "crosswalk", "equilibrium_start", "brake_event", "pedestrians",
                                 "jaywalk", "barriers", "cones", "construction_vehicle", "cut_in"])
def test_marginals_match_the_default_world(rates, key):
    default, oracle, _, _ = rates
    assert abs(default[key] - oracle[key]) <= _tol(default[key], N, oracle[key], N), (key, default[key], oracle[key])


def test_crossing_traffic_shrinks_by_the_junction_share(rates):
    # Crossing traffic needs a junction: P_oracle(crossing) = P_default(crossing) * P(junction).
    default, oracle, _, _ = rates
    expected = default["crossing_traffic"] * default["junction"]
    assert abs(oracle["crossing_traffic"] - expected) <= _tol(expected, N, oracle["crossing_traffic"], N)
    assert oracle["crossing_traffic"] < 0.7 * default["crossing_traffic"]


@pytest.mark.parametrize("effect,given", [("brake_event", "junction"), ("ped", "crosswalk"), ("cones", "barriers")])
def test_correlations_are_gone(rates, effect, given):
    default, oracle, d_lat, o_lat = rates
    gap_default = default[f"{effect}_given_{given}"] - default[f"{effect}_given_no_{given}"]
    assert gap_default > 0.4, (effect, given, gap_default)  # the confounder, strong in the default world
    cond = {"junction": lambda x: x.road_type in ("intersection", "t_junction"),
            "crosswalk": lambda x: x.road_type in ("intersection", "t_junction") or x.midblock_crosswalk,
            "barriers": lambda x: x.barriers}[given]
    n_yes = _cond_n(o_lat, cond)
    p_yes, p_no = oracle[f"{effect}_given_{given}"], oracle[f"{effect}_given_no_{given}"]
    assert abs(p_yes - p_no) <= _tol(p_yes, n_yes, p_no, N - n_yes), (effect, given, p_yes, p_no)


def test_counterfactual_splits_are_refused_by_the_oracle_draw():
    with pytest.raises(ValueError, match="cf_jaywalk"):
        decorrelated_latents(np.random.default_rng(0), WorldConfig(), "cf_jaywalk", 10)


def _cfg(**over):
    return apply_overrides(world_preset("smoke"), ["sensors=[raster]"] + [f"{k}={v}" for k, v in over.items()])


def _reference_shard(cfg, split, shard, n):
    """The generation loop as it was before the oracle existed (draw_latents, always)."""
    from causalvad.world.config import SPLITS
    from causalvad.world.frames import build_frames
    from causalvad.world.scenario import build_scene
    from causalvad.world.simulate import SceneFailed, run_scene

    samples, scene_no = [], 0
    while len(samples) < n:
        for attempt in range(cfg.max_scene_attempts):
            draw_seq, sensor_seq = np.random.SeedSequence([cfg.seed, SPLITS.index(split), shard, scene_no, attempt]).spawn(2)
            rng = np.random.default_rng(draw_seq)
            num_frames = int(rng.integers(cfg.min_frames, cfg.max_frames + 1))
            scene = build_scene(rng, cfg, draw_latents(rng, cfg, split, num_frames))
            try:
                sim = run_scene(scene, cfg.collision_margin)
            except SceneFailed:
                continue
            samples += build_frames(sim, cfg, split, scene_no, f"{split}-{shard:05d}-{scene_no:04d}",
                                    min(num_frames, n - len(samples)), cfg.sensors, sensor_seq)
            break
        scene_no += 1
    return samples


def test_decorrelated_false_leaves_generation_byte_identical():
    cfg = _cfg(decorrelated="false")
    got, ref = _pack(generate_shard(cfg, "train", 1, 12)), _pack(_reference_shard(cfg, "train", 1, 12))
    assert sorted(got) == sorted(ref)
    for name in ref:
        assert got[name].dtype == ref[name].dtype and np.array_equal(got[name], ref[name]), name
    assert "decorrelated" not in _meta_config(cfg)  # old stores' manifests still match (resume)
    # The oracle changes train/val only; the counterfactual suites keep their draws.
    oracle = _cfg(decorrelated="true")
    assert _meta_config(oracle)["decorrelated"] is True
    cf = _pack(generate_shard(oracle, "cf_jaywalk", 0, 8))
    assert np.array_equal(cf["context"], _pack(generate_shard(cfg, "cf_jaywalk", 0, 8))["context"])
    train = generate_shard(oracle, "train", 1, 12)
    assert all(s.context["scene_decorrelated"] is True for s in train)
    assert all("scene_decorrelated" not in json.loads(c) for c in got["context"])


@pytest.fixture(scope="module")
def two_worlds(tmp_path_factory):
    root = tmp_path_factory.mktemp("oracle")
    small = dict(num_train=20, num_val=10, samples_per_shard=10)
    generate_world(root / "default", _cfg(**small), splits=["train", "val"], progress=False, workers=1)
    generate_world(root / "oracle", _cfg(decorrelated="true", **small), splits=["train", "val"], progress=False, workers=1)
    return root


def test_oracle_store_records_the_mode(two_worlds):
    manifest = json.loads((two_worlds / "oracle" / "train" / "manifest.json").read_text())
    assert manifest["meta"]["config"]["decorrelated"] is True
    assert all(s.context["scene_decorrelated"] for s in open_store(two_worlds / "oracle", "val"))


def test_world_stats_compare_prints_both_worlds(two_worlds, capsys):
    a, b = str(two_worlds / "default"), str(two_worlds / "oracle")
    assert cli.main(["world-stats", "--data", a, "--compare", b]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("statistic"))
    assert header.split()[1:] == ["A", "train", "B", "train", "A", "val", "B", "val"]
    for row in ("decel_rate", "pedestrian_rate", "crosswalk_rate", "cones_rate", "barriers_rate", "cut_in_rate",
                "scene_p_brake_event_given_junction", "p_ped_given_no_crosswalk", "boxes_pedestrian"):
        assert any(line.startswith(row + " ") for line in out.splitlines()), row
    assert f"A = {a}" in out and f"B = {b}" in out
    assert cli.main(["world-stats", "--data", a, "--compare", b, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["splits"] == ["train", "val"] and data["b"]["stats"]["train"]["samples"] == 20


def test_world_stats_compare_bad_path(two_worlds, capsys):
    missing = two_worlds / "nowhere"
    assert cli.main(["world-stats", "--data", str(two_worlds / "default"), "--compare", str(missing)]) == 1
    assert str(missing) in capsys.readouterr().err
    with pytest.raises(StoreError, match="no store split"):
        from causalvad.world.stats import compare_world_stats

        compare_world_stats(missing, two_worlds / "oracle")


def test_config_rejects_a_non_boolean(capsys):
    with pytest.raises(ConfigError, match="decorrelated"):
        apply_overrides(world_preset("smoke"), ["decorrelated=maybe"])
    with pytest.raises(ConfigError, match="'decorrelated' is 'maybe'"):
        WorldConfig(decorrelated="maybe").validate()
    assert cli.main(["generate", "--out", "/nonexistent/never", "--preset", "smoke", "decorrelated=maybe"]) == 1
    assert "decorrelated" in capsys.readouterr().err
