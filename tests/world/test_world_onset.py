"""Onset scenes (causalvad.world.onset): the shared past, the share and the knob coupling, the
oracle's chance-level correlates, and the onset-state rows of the exposure statistics."""

from __future__ import annotations

import numpy as np
import pytest

from causalvad.config import ConfigError, apply_overrides
from causalvad.world import onset as O
from causalvad.world.config import world_preset
from causalvad.world.exposure import ExposureConfig, exposure_stats
from causalvad.world.frames import build_frames
from causalvad.world.generate import generate_shard
from causalvad.world.latents import draw_latents, junction_share, midblock_crosswalk_share
from causalvad.world.pairs import Drop, PairsConfig

SCENE_NUMBERS = 4000  # plans drawn per rate test: latent draws only, about a second


def _cfg(*overrides):
    return apply_overrides(world_preset("smoke"), ["sensors=raster", *overrides])


def _kept(cfg, cause, correlate, seed=0):
    """The first kept attempt at an onset of ``cause`` (attempt streams of the test's own)."""
    pcfg = PairsConfig(onset_lead_s=cfg.onset_lead_s, response_floor=cfg.onset_response_floor)
    for attempt in range(40):
        try:
            return O._attempt(cfg, pcfg, "train", cause, correlate, np.random.SeedSequence([seed, attempt]))
        except Drop:
            continue
    raise AssertionError(f"no {cause} onset kept in 40 attempts")


def _key_step(built):
    return int(round(2.0 / built.onset.scene.dt)) + built.k * int(round(0.5 / built.onset.scene.dt))


def test_onset_scene_shares_the_event_free_past_up_to_the_onset():
    cfg = _cfg()
    built = _kept(cfg, "lead_braking", False)
    step, dt = _key_step(built), built.onset.scene.dt
    fact, onset = built.factual, built.onset
    # The ego: replayed through the key step (state and controls), the expert's own after it.
    np.testing.assert_array_equal(fact.ego.xy[:step + 2], onset.ego.xy[:step + 2])
    np.testing.assert_array_equal(fact.ego.speed[:step + 2], onset.ego.speed[:step + 2])
    assert not np.allclose(fact.ego.xy[step + 10:], onset.ego.xy[step + 10:])
    # The lead: the same until it starts braking, onset_lead_s before the key frame; slower after.
    lead = next(r for r, sp in enumerate(onset.tracks.specs) if sp.role == "lead")
    lead_f = next(r for r, sp in enumerate(fact.tracks.specs) if sp.role == "lead")
    t_on = int(round((step * dt - cfg.onset_lead_s) / dt))
    np.testing.assert_allclose(onset.tracks.xy[lead, :t_on + 1], fact.tracks.xy[lead_f, :t_on + 1], atol=1e-9)
    assert onset.tracks.speed[lead, step] < fact.tracks.speed[lead_f, step] - 1.0
    # The key frame a planner sees: same past (history, status, CAN bus), different future.
    n = built.k + 1
    a = build_frames(fact, cfg, "train", 0, "f", n, cfg.sensors, np.random.SeedSequence(1), first_frame=built.k)[0]
    b = build_frames(onset, cfg, "train", 0, "o", n, cfg.sensors, np.random.SeedSequence(1), first_frame=built.k)[0]
    for field in ("ego_pose", "ego_history", "ego_status", "can_bus"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert np.abs(a.ego_future - b.ego_future).max() >= cfg.onset_response_floor
    assert built.response >= cfg.onset_response_floor


def test_onset_frames_start_at_the_key_frame_and_record_the_onset():
    cfg = _cfg("onset_share=1.0", "num_train=30")
    samples = generate_shard(cfg, "train", 0, 30)
    assert len(samples) == 30 and all("onset" in s.context for s in samples)
    firsts = {}
    for s in samples:
        firsts.setdefault(s.scene, s)
    for first in firsts.values():
        ctx = first.context
        assert ctx["frame_index"] == ctx["onset_key_frame"] and ctx["onset_age_s"] == pytest.approx(cfg.onset_lead_s)
        assert ctx["onset"] in O.CAUSES and ctx["onset_response"] >= cfg.onset_response_floor
        assert first.timestamp == pytest.approx(0.5 * ctx["frame_index"])
    stats = exposure_stats({"context": [s.context for s in samples], "ego_status": np.stack([s.ego_status for s in samples])})
    assert stats["onset_scene_frames"] == 30 and stats["onset_key_frames"] == len(firsts)
    # The counterfactual suites never hold onset scenes.
    assert not any("onset" in s.context for s in generate_shard(cfg, "cf_jaywalk", 0, 10))


def test_ordinary_scenes_are_those_of_the_world_without_onsets():
    with_onsets = generate_shard(_cfg("onset_share=0.5"), "train", 0, 40)
    without = {s.token: s for s in generate_shard(_cfg("onset_share=0"), "train", 0, 80)}
    ordinary = [s for s in with_onsets[:-20] if "onset" not in s.context]  # the shard's last scene may be cut
    assert ordinary and any("onset" in s.context for s in with_onsets)
    for s in ordinary:
        twin = without[s.token]
        np.testing.assert_array_equal(s.raster, twin.raster)
        np.testing.assert_array_equal(s.ego_future, twin.ego_future)
        assert s.context == twin.context


def _plans(cfg):
    return [p for p in (O.onset_plan(cfg, "train", 0, n) for n in range(SCENE_NUMBERS)) if p is not None]


def _within(count, total, p, sigmas=4.0):
    return abs(count - total * p) <= sigmas * np.sqrt(total * p * (1 - p)) + 1


def test_share_and_knob_coupling_rates():
    # Knobs below 1 so that jaywalkers are common enough to count (uncoupled scenes).
    cfg = _cfg("onset_share=0.3", "co_occurrence=0.4", "intersection_decel=0.6")
    plans = _plans(cfg)
    assert _within(len(plans), SCENE_NUMBERS, 0.3)  # 4 sigma: 1,200 +- 116
    for cause, knob in (("jaywalker", 0.4), ("lead_braking", 0.6)):
        coins = [c for name, c, _ in plans if name == cause]
        assert len(coins) >= 50, cause
        assert _within(sum(coins), len(coins), knob), (cause, sum(coins), len(coins))
    assert not any(c for name, c, _ in plans if name in ("cut_in", "crossing_traffic", "crosswalk_pedestrian"))
    assert O.onset_plan(_cfg("onset_share=0.3"), "cf_jaywalk", 0, 0) is None
    assert not _plans(_cfg("onset_share=0"))


def test_the_oracle_draws_its_correlates_at_chance():
    cfg = _cfg("onset_share=0.3", "co_occurrence=0.4", "intersection_decel=0.6", "decorrelated=true")
    plans = _plans(cfg)
    for cause, chance in (("jaywalker", midblock_crosswalk_share(cfg)), ("lead_braking", junction_share(cfg))):
        coins = [c for name, c, _ in plans if name == cause]
        # No more often than chance: a one-sided 4-sigma bound, and near it (the coin is chance).
        assert sum(coins) <= len(coins) * chance + 4 * np.sqrt(len(coins) * chance * (1 - chance)) + 1, cause
        assert _within(sum(coins), len(coins), chance), cause
    # Same scene, same cause in both worlds (common random numbers): only the coin's rate differs.
    default = {p[2][3]: p[0] for p in _plans(_cfg("onset_share=0.3", "co_occurrence=0.4", "intersection_decel=0.6"))}
    assert {p[2][3]: p[0] for p in plans} == default


def test_chance_rates_are_the_latent_draws():
    cfg = world_preset("smoke")
    rng = np.random.default_rng(3)
    draws = [draw_latents(rng, cfg, "train", 10) for _ in range(6000)]
    junction = [d.road_type in ("intersection", "t_junction") for d in draws]
    assert _within(sum(junction), len(junction), junction_share(cfg))
    midblock = [d.midblock_crosswalk for d in draws if d.road_type in ("straight", "curve")]
    assert _within(sum(midblock), len(midblock), midblock_crosswalk_share(cfg))


def _crosswalk_offsets(built):
    """Route distances (m) from the jaywalker's crossing line to each crosswalk of the onset scene."""
    scene = built.onset.scene
    walker = next(sp for sp in scene.specs if sp.role == "jaywalker")
    s_cross = float(scene.route.project(walker.path.points.mean(axis=0))[0])
    return [abs(float(scene.route.project(cw.centre)[0]) - s_cross) for cw in scene.road.crosswalks]


def test_correlates_are_placed_with_the_cause_only_in_the_default_world():
    default, oracle = _cfg(), _cfg("decorrelated=true")
    near = _crosswalk_offsets(_kept(default, "jaywalker", True))
    assert len(near) == 1 and O.CROSSWALK_NEAR_M[0] - 0.3 <= near[0] <= O.CROSSWALK_NEAR_M[1] + 0.3
    assert _crosswalk_offsets(_kept(default, "jaywalker", False)) == []
    for seed in range(3):
        assert min(_crosswalk_offsets(_kept(oracle, "jaywalker", True, seed))) >= O.CROSSWALK_CLEARANCE_M
    # The default world's braking lead brakes with the junction 16-30 m ahead at its key frame.
    built = _kept(default, "lead_braking", True)
    scene = built.onset.scene
    ahead = float(scene.route.project(scene.road.junction)[0] - scene.route.project(built.onset.ego.xy[_key_step(built)])[0])
    assert scene.road.junction is not None and 16.0 <= ahead <= 30.0
    assert _kept(oracle, "lead_braking", True).onset.scene.road.junction is not None


def test_onset_config_is_checked():
    for override, field in (("onset_share=1.5", "onset_share"), ("onset_lead_s=2.5", "onset_lead_s"),
                            ("onset_response_floor=-1", "onset_response_floor"), ("onset_attempts=0", "onset_attempts")):
        with pytest.raises(ConfigError, match=field):
            apply_overrides(world_preset("smoke"), [override]).validate()


def test_onset_states_on_hand_built_frames():
    # Frame 0: a car 20 m ahead in the lane at 4 m/s, ego 10 m/s (closing 6); a pedestrian 1 m
    # off the path 10 m ahead. Frame 1: the car closes at 1 m/s only, the pedestrian is behind.
    # Frame 2: same as 0 but the ego already brakes (not calm). Frame 3: the car is in the next lane.
    boxes = np.zeros((7, 7))
    boxes[:, :2] = [[0.5, 20], [1.0, 10], [0.5, 20], [1.0, -5], [0.5, 20], [1.0, 10], [3.5, 20]]
    labels = np.array([0, 8, 0, 8, 0, 8, 0])
    velocities = np.zeros((7, 2))
    velocities[:, 1] = [4.0, 0.0, 9.0, 0.0, 4.0, 0.0, 4.0]
    status = np.zeros((4, 5))
    status[:, 1] = 10.0
    status[2, 3] = -2.0
    context = [{"speed": 10.0, "min_future_speed": v} for v in (7.0, 9.5, 7.0, 7.0)]
    data = {"context": context, "ego_status": status, "boxes": boxes, "velocities": velocities, "labels": labels,
            "n_boxes": np.array([2, 2, 2, 1])}
    stats = exposure_stats(data)
    assert (stats["calm_lead_closing_frames"], stats["calm_lead_closing_brakes"]) == (1, 1)
    assert (stats["calm_ped_in_path_frames"], stats["calm_ped_in_path_brakes"]) == (1, 1)
    wide = exposure_stats(data, ExposureConfig(lane_half_m=4.0, closing_mps=0.5))
    assert (wide["calm_lead_closing_frames"], wide["calm_lead_closing_brakes"]) == (3, 2)  # frames 0, 1, 3
