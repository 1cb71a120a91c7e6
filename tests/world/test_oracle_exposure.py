"""The exposure-preserving oracle (decorrelated=true, oracle_mode=exposure): the default world's
causes, on an independent map, keeping their timing through virtual anchors, so each cause acts
on the expert about as often as in the default world while no map correlate travels with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from causalvad.config import ConfigError, apply_overrides
from causalvad.world.config import WorldConfig, world_preset
from causalvad.world.generate import _meta_config, generate_world
from causalvad.world.latents import draw_latents
from causalvad.world.oracle import decorrelated_latents, latent_rates, oracle_latents
from causalvad.world.oracle_exposure import exposure_latents
from causalvad.world.scenario import build_scene
from causalvad.world.stats import world_stats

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


SMALL = ["sensors=[raster]", "num_train=600", "num_val=10", "samples_per_shard=100"]
# Of the default world's count, on 600 train frames of the smoke config (seed 0). At this size
# only crossing pedestrians are frequent enough to test (83 frames, 53 with the expert braking);
# the measured gap is 14 % / 17 % and the first oracle's 37 % / 40 %. On the nano world (8,000
# frames) the gap is 11 % / 9 %; the rarer causes are compared there (results in the report).
TOLERANCE = 0.25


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
    assert abs(oracle["expert_brakes"] - default["expert_brakes"]) <= 0.1 * default["expert_brakes"]
    assert oracle["crosswalk_no_ped_frames"] > default["crosswalk_no_ped_frames"]


def test_oracle_meta_records_the_mode():
    assert _meta_config(WorldConfig(decorrelated=True))["oracle_mode"] == "exposure"
    assert "oracle_mode" not in _meta_config(WorldConfig())
