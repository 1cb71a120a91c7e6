"""The exposure-preserving oracle (decorrelated=true, oracle_mode=exposure): the default world's
causes, on an independent map, keeping their timing through virtual anchors, so each cause acts
on the expert about as often as in the default world while no map correlate travels with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from causalvad.config import ConfigError, apply_overrides
from causalvad.world.config import WorldConfig, world_preset
from causalvad.world.exposure import presence
from causalvad.world.generate import _meta_config, generate_world
from causalvad.world.latents import draw_latents
from causalvad.world.oracle import decorrelated_latents, latent_rates, oracle_latents
from causalvad.world.oracle_exposure import exposure_latents, exposure_scene
from causalvad.world.scenario import build_scene, first_conflict
from causalvad.world.stats import _read_split, world_stats

CAUSE_FIELDS = ("pedestrians", "jaywalk", "lead_braking", "cut_in", "cones", "cruise", "equilibrium_start", "density", "weather")
MAP_FIELDS = ("road_type", "maneuver", "arms", "midblock_crosswalk", "barriers", "construction_vehicle")
N = 3000


def test_causes_are_the_default_scenes_own_and_the_map_a_second_draw():
    for seed in range(40):
        oracle = exposure_latents(np.random.default_rng(seed), WorldConfig(), "train", 12)
        rng = np.random.default_rng(seed)
        causes, road = draw_latents(rng, WorldConfig(), "train", 12), draw_latents(rng, WorldConfig(), "train", 12)
        for key in CAUSE_FIELDS:  # common random numbers with the default world's scene
            assert getattr(oracle, key) == getattr(causes, key), key
        for key in MAP_FIELDS:
            assert getattr(oracle, key) == getattr(road, key), key
        assert oracle.crossing_traffic == (road.crossing_traffic and road.road_type in ("intersection", "t_junction"))
        assert oracle.ped_at_crosswalk is False and oracle.event_at_junction is False and oracle.coupled is False
        assert oracle.cross_at_anchor == (causes.pedestrians and causes.ped_at_crosswalk)
        assert oracle.brake_at_anchor == (causes.lead_braking and causes.event_at_junction)
        if oracle.brake_at_anchor:
            assert oracle.anchor_junction_m > 10.0  # the junction centre lies beyond the box's half size
    # The mode is a config value; "marginals" is the first oracle, unchanged.
    cfg = WorldConfig(oracle_mode="marginals")
    assert oracle_latents(np.random.default_rng(3), cfg, "val", 10) == decorrelated_latents(np.random.default_rng(3), cfg, "val", 10)
    with pytest.raises(ConfigError, match="oracle_mode"):
        WorldConfig(oracle_mode="both").validate()
    with pytest.raises(ValueError, match="cf_jaywalk"):
        exposure_latents(np.random.default_rng(0), WorldConfig(), "cf_jaywalk", 10)


@pytest.fixture(scope="module")
def draws():
    rng_d, rng_o = np.random.default_rng(21), np.random.default_rng(22)
    default = [draw_latents(rng_d, WorldConfig(), "train", 10) for _ in range(N)]
    oracle = [exposure_latents(rng_o, WorldConfig(), "train", 10) for _ in range(N)]
    return default, oracle


def _gap(latents, effect, given):
    e = np.array([bool(effect(x)) for x in latents])
    g = np.array([bool(given(x)) for x in latents])
    tol = 4 * np.sqrt(max(e.mean() * (1 - e.mean()), 1e-4) * (1 / g.sum() + 1 / (~g).sum()))  # 4 standard errors
    return e[g].mean() - e[~g].mean(), tol


JUNCTION = lambda x: x.road_type in ("intersection", "t_junction")  # noqa: E731
CROSSWALK = lambda x: JUNCTION(x) or x.midblock_crosswalk  # noqa: E731


@pytest.mark.parametrize("effect,given", [
    (lambda x: x.lead_braking, JUNCTION),  # braking leads not tied to junctions
    (lambda x: x.cross_at_anchor or x.ped_at_crosswalk, CROSSWALK),  # crossing pedestrians not tied to paint
    (lambda x: x.jaywalk, CROSSWALK),  # jaywalkers not tied to its absence
    (lambda x: x.pedestrians, CROSSWALK),
    (lambda x: x.cones, lambda x: x.barriers),
])
def test_no_map_correlate_travels_with_a_cause(draws, effect, given):
    default, oracle = draws
    gap, tol = _gap(oracle, effect, given)
    assert abs(gap) <= tol, (gap, tol)
    assert abs(_gap(default, effect, given)[0]) > tol  # it did in the default world


def test_cause_marginals_are_kept(draws):
    default, oracle = latent_rates(draws[0]), latent_rates(draws[1])
    for key in ("pedestrians", "jaywalk", "cut_in", "cones", "junction", "crosswalk", "turn", "crossing_traffic"):
        tol = 4 * np.sqrt(max(default[key] * (1 - default[key]), 1e-4) * 2 / N)
        assert abs(default[key] - oracle[key]) <= tol, (key, default[key], oracle[key])


def test_crossing_pedestrians_cross_at_the_anchor_with_no_paint():
    rng = np.random.default_rng(5)
    base = draw_latents(rng, WorldConfig(), "train", 12)
    latents = dataclasses.replace(base, road_type="straight", maneuver="straight", arms=(), midblock_crosswalk=False,
                                  pedestrians=True, ped_at_crosswalk=False, jaywalk=False, coupled=False,
                                  cross_at_anchor=True, anchor_crosswalks_m=(40.0,))
    scene = build_scene(np.random.default_rng(6), WorldConfig(), latents)
    assert scene.road.crosswalks == []  # no paint on the map
    crossers = [sp for sp in scene.specs if sp.role == "pedestrian"]
    assert crossers
    for sp in crossers:
        s, d = scene.route.project(sp.path.points)
        assert np.ptp(d) > 5.0  # walks across the road
        assert abs(float(np.mean(s)) - (scene.s0 + 40.0)) < 1.5  # where its crosswalk would have been


# onset_share=0: how the oracles lay out their ordinary scenes is what is compared here; onset
# scenes are the same plan in every mode (tests/world/test_world_onset.py) and only dilute it.
SMALL = ["sensors=[raster]", "num_train=600", "num_val=10", "samples_per_shard=100", "onset_share=0"]
# Of the default world's count, on 600 train frames of the smoke config (seed 0). At this size
# only crossing pedestrians are frequent enough to test (83 frames, 53 with the expert braking);
# the measured gap is 4 % / 13 % (80 / 60; 14 % / 17 % before the oracle lent the default
# scene's agents) and the first oracle's 37 % / 40 %. On the nano world (8,000 frames) the gap is
# 8 % / 6 %; the rarer causes are compared there (the oracle_exposure docstring).
TOLERANCE = 0.25
# The expert's total braking: 130 -> 156 frames here (+20 %; one standard deviation of a
# 40-scene count is ~19 %, from a bootstrap over the nano world's scenes); on nano +7 %.
BRAKING_TOLERANCE = 0.3


@pytest.fixture(scope="module")
def small_worlds(tmp_path_factory):
    root = tmp_path_factory.mktemp("exposure")
    for name, over in (("default", []), ("exposure", ["decorrelated=true"]), ("marginals", ["decorrelated=true", "oracle_mode=marginals"])):
        cfg = apply_overrides(world_preset("smoke"), SMALL + over)
        generate_world(root / name, cfg, splits=["train"], progress=False, workers=1)
    return {name: world_stats(root / name)["train"] for name in ("default", "exposure", "marginals")}


@pytest.mark.slow  # three 600-frame worlds: ~25 s of one core
def test_oracle_keeps_exposure_on_a_small_world(small_worlds):
    default, oracle, first = small_worlds["default"], small_worlds["exposure"], small_worlds["marginals"]
    for key in ("crossing_pedestrian_brakes", "crossing_pedestrian_frames"):
        assert default[key] >= 50, (key, default[key])  # enough frames for the tolerance to mean something
        assert abs(oracle[key] - default[key]) <= TOLERANCE * default[key], (key, default[key], oracle[key])
        # The first oracle, which sent crosswalk pedestrians to the sidewalk, does not.
        assert abs(first[key] - default[key]) > TOLERANCE * default[key], (key, default[key], first[key])
    # The total braking is kept, and the crosswalk correlate no longer carries the pedestrians.
    assert abs(oracle["expert_brakes"] - default["expert_brakes"]) <= BRAKING_TOLERANCE * default["expert_brakes"]
    assert oracle["crosswalk_no_ped_frames"] > default["crosswalk_no_ped_frames"]


def _crossing_m(sp, scene):
    """Arclength (m) from the ego's start where a pedestrian's path meets the route."""
    return first_conflict(sp.path, scene.route)[1] - scene.s0


def test_the_oracle_scene_lends_the_default_scenes_own_cause_agents():
    cfg, lent = WorldConfig(), {"lead": 0, "cut_in": 0, "jaywalker": 0, "pedestrian": 0}
    for seed in range(60):
        rng, twin = np.random.default_rng(seed), np.random.default_rng(seed)
        oracle = exposure_scene(rng, cfg, "train", 12)
        default = build_scene(twin, cfg, draw_latents(twin, cfg, "train", 12))  # the default world's scene
        check = np.random.default_rng(seed)  # the draws it consumes: the latents and one layout
        build_scene(check, cfg, exposure_latents(check, cfg, "train", 12))
        assert rng.random() == check.random()
        assert oracle.latents.road_type == exposure_latents(np.random.default_rng(seed), cfg, "train", 12).road_type
        assert oracle.v0 == default.v0  # the ego starts as behind the default scene's lead
        for role in ("lead", "cut_in"):  # the same car, the same distance ahead of the ego, the same schedule
            mine = [sp for sp in oracle.specs if sp.role == role]
            theirs = [sp for sp in default.specs if sp.role == role]
            assert len(mine) == len(theirs)
            lent[role] += len(mine)
            for a, b in zip(mine, theirs):
                assert a.path is oracle.route and a.size == b.size and a.d0 == b.d0
                assert a.s0 - oracle.s0 == pytest.approx(b.s0 - default.s0)
                assert np.array_equal(a.v_des, b.v_des)
        for role in ("jaywalker", "pedestrian"):  # crossing the route where, and when, they crossed it
            mine = [sp for sp in oracle.specs if sp.role == role]
            theirs = [sp for sp in default.specs if sp.role == role and first_conflict(sp.path, default.route)[0] is not None]
            assert len(mine) == len(theirs)
            lent[role] += len(mine)
            for a, b in zip(mine, theirs):
                assert _crossing_m(a, oracle) == pytest.approx(_crossing_m(b, default), abs=1.0)
                assert np.array_equal(a.v_des, b.v_des) and a.s0 == b.s0
        if default.latents.road_type in ("intersection", "t_junction") and oracle.latents.road_type == "straight":
            assert not oracle.road.crosswalks or oracle.latents.midblock_crosswalk  # no paint came along
    assert min(lent.values()) > 0, lent  # every kind of cause agent was lent at least once


LENT = ("jaywalk", "lead_braking", "cut_in", "crossing_pedestrian")  # the causes the default scene lends
# Of the default world's presence frames of LENT, on 300 train frames of the smoke config (seed
# 0): the share that differ scene by scene (sum over scenes and causes of |oracle - default|)
# is 4 / 42 lending the default scene's agents and 37 / 42 drawing their layout afresh on the
# new map (the oracle before the lending; 34 / 61 at seed 1); crossing-pedestrian frames 42 -> 41.
SCENE_TOLERANCE = 0.3
TOTAL_TOLERANCE = 0.15


def _presence_by_scene(root) -> dict:
    data = _read_split(root, "train")
    present, out = presence(data["context"]), {}
    for cause in LENT:
        for scene in np.array(data["scene"])[present[cause]]:
            out[cause, scene] = out.get((cause, scene), 0) + 1
    return out


def test_oracle_keeps_each_scenes_exposure_on_a_small_world(tmp_path):
    over = ["sensors=[raster]", "num_train=300", "num_val=10", "samples_per_shard=100"]
    for name, extra in (("default", []), ("oracle", ["decorrelated=true"])):
        generate_world(tmp_path / name, apply_overrides(world_preset("smoke"), over + extra), splits=["train"], progress=False, workers=1)
    default, oracle = _presence_by_scene(tmp_path / "default"), _presence_by_scene(tmp_path / "oracle")
    total = sum(default.values())
    assert total >= 30, total  # enough cause frames for the tolerance to mean something
    moved = sum(abs(default.get(k, 0) - oracle.get(k, 0)) for k in set(default) | set(oracle))
    assert moved <= SCENE_TOLERANCE * total, (moved, total)
    a, b = (world_stats(tmp_path / name)["train"] for name in ("default", "oracle"))
    assert abs(b["crossing_pedestrian_frames"] - a["crossing_pedestrian_frames"]) <= TOTAL_TOLERANCE * a["crossing_pedestrian_frames"]
    assert b["crosswalk_no_ped_frames"] > a["crosswalk_no_ped_frames"]  # the paint no longer brings the pedestrians


def test_oracle_meta_records_the_mode():
    assert _meta_config(WorldConfig(decorrelated=True))["oracle_mode"] == "exposure"
    assert "oracle_mode" not in _meta_config(WorldConfig())
