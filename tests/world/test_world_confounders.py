"""Each confounder on the generated frames: present in train at strength 1, absent at 0, broken in
its counterfactual suite (``world_stats`` numbers, with margins). Slow: four worlds of
1,500-3,900 samples (about two minutes on two cores)."""

import pytest

from causalvad.config import apply_overrides
from causalvad.world.config import COUNTERFACTUAL_SPLITS, world_preset
from causalvad.world.generate import generate_world
from causalvad.world.stats import world_stats

pytestmark = [pytest.mark.slow, pytest.mark.first]  # its world takes minutes: a worker starts with it


def make_worlds(root, seed=11):
    """Stats of: all knobs on (train, val, every suite); and train with knobs off, in groups
    whose statistics do not interfere: straight_bias alone, ego_inertia alone, and all but
    straight_bias together (so that straight routes through junctions stay common)."""
    base = apply_overrides(world_preset("nano"), ["num_train=2000", "num_val=1000", "num_cf=300", f"seed={seed}"])
    generate_world(root / "on", base, splits=["train", "val", *COUNTERFACTUAL_SPLITS], progress=False)
    off = {"straight_bias": ["straight_bias=0"], "ego_inertia": ["ego_inertia=0"],
           "events": ["intersection_decel=0", "co_occurrence=0", "map_inertia=0", "ego_inertia=0"]}
    stats = {"on": world_stats(root / "on")}
    sizes = {"straight_bias": 1500, "ego_inertia": 1500, "events": 3000}  # scene-level rates need scenes
    for name, overrides in off.items():
        cfg = apply_overrides(base, overrides + [f"num_train={sizes[name]}"])
        generate_world(root / name, cfg, splits=["train"], progress=False)
        stats[name] = world_stats(root / name)["train"]
    return stats


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    stats = make_worlds(tmp_path_factory.mktemp("confounders"))
    return stats["on"], stats


def test_val_matches_train(worlds):
    on, _ = worlds
    # Scenes are the sampling unit (~70 in val), so the margins are wide.
    for key, margin in (("straight", 0.1), ("p_ped_given_crosswalk", 0.15), ("decel_rate", 0.12)):
        assert abs(on["train"][key] - on["val"][key]) < margin, key


def test_straight_bias(worlds):
    on, off = worlds
    assert 0.68 < on["train"]["straight"] < 0.86
    assert off["straight_bias"]["straight"] < 0.6 and on["train"]["straight"] - off["straight_bias"]["straight"] > 0.2


def test_intersection_decelerate(worlds):
    on, off = worlds
    off = off["events"]
    gap_on = on["train"]["p_decel_straight_given_intersection"] - on["train"]["p_decel_straight_given_no_intersection"]
    gap_off = off["p_decel_straight_given_intersection"] - off["p_decel_straight_given_no_intersection"]
    assert gap_on > 0.15 and gap_off < gap_on - 0.15
    # The events the knob places: at junctions when on, anywhere when off.
    ev_on = on["train"]["p_brake_event_given_intersection"] - on["train"]["p_brake_event_given_no_intersection"]
    ev_off = off["p_brake_event_given_intersection"] - off["p_brake_event_given_no_intersection"]
    p_int, p_mid = on["train"]["p_brake_event_given_intersection"], on["train"]["p_brake_event_given_no_intersection"]
    assert ev_on > 0.04 and p_int > 2.5 * p_mid and abs(ev_off) < 0.06
    # Broken: empty intersections do not slow the expert; mid-block braking does.
    assert on["cf_empty_intersection"]["p_decel_given_intersection"] < 0.15
    assert on["cf_midblock_brake"]["p_decel_given_no_intersection"] > on["train"]["p_decel_given_no_intersection"] + 0.15
    assert on["cf_midblock_brake"]["lead_braking_rate"] > 4 * on["train"]["lead_braking_rate"]


def test_pedestrians_with_crosswalks(worlds):
    on, off = worlds
    off = off["events"]
    t = on["train"]
    assert t["scene_p_ped_given_crosswalk"] - t["scene_p_ped_given_no_crosswalk"] > 0.5
    assert t["p_ped_given_crosswalk"] - t["p_ped_given_no_crosswalk"] > 0.3
    assert abs(off["scene_p_ped_given_crosswalk"] - off["scene_p_ped_given_no_crosswalk"]) < 0.15
    j = on["cf_jaywalk"]
    assert j["scene_p_ped_given_no_crosswalk"] == 1.0 and j["p_ped_given_no_crosswalk"] > 0.5
    assert j["jaywalk_rate"] > 0.12 and t["jaywalk_rate"] < 0.03


def test_cones_with_barriers(worlds):
    on, off = worlds
    off = off["events"]
    t = on["train"]
    assert t["scene_p_cones_given_barriers"] > 0.95 and t["scene_p_cones_given_no_barriers"] < 0.05
    # ~40 scenes with barriers: the margin is about three standard errors.
    assert abs(off["scene_p_cones_given_barriers"] - off["scene_p_cones_given_no_barriers"]) < 0.25
    c = on["cf_cones_alone"]
    assert c["scene_p_cones_given_no_barriers"] > 0.95 and c["p_cones_given_no_barriers"] > 0.5


def test_map_inertia_cut_ins(worlds):
    on, off = worlds
    assert on["train"]["cut_in_rate"] < 0.02
    assert off["events"]["cut_in_rate"] > on["train"]["cut_in_rate"] + 0.02
    assert on["cf_cut_in"]["cut_in_rate"] > 0.12


def test_ego_inertia(worlds):
    on, off = worlds
    t, no_inertia = on["train"], off["ego_inertia"]
    # Speed changes mid-block: rare at strength 1, about twice as common at 0 (same other knobs).
    assert no_inertia["p_speed_change_midblock"] > t["p_speed_change_midblock"] + 0.08
    assert t["p_speed_change_midblock"] < 0.25
    # Broken: in the event suites the history says "steady" but the future changes speed.
    for split in ("cf_midblock_brake", "cf_jaywalk", "cf_cut_in"):
        assert on[split]["p_speed_change_midblock"] > t["p_speed_change_midblock"] + 0.1, split
