"""Bench2Drive-style DS / SR on hand-made route records."""

import pytest

from causalvad.sim.driving_score import aggregate, route_score


def test_clean_route():
    assert route_score(1.0, []) == {"ds": 100.0, "rc": 1.0, "penalty": 1.0, "success": True}


def test_penalties_multiply():
    s = route_score(0.8, [{"kind": "collision_vehicle"}, {"kind": "collision_pedestrian"}])
    assert s["ds"] == pytest.approx(100 * 0.8 * 0.6 * 0.5) and not s["success"]
    assert route_score(1.0, [{"kind": "collision_static"}])["ds"] == pytest.approx(65.0)
    assert route_score(0.5, [{"kind": "scenario_timeout"}])["ds"] == pytest.approx(35.0)


def test_off_road_costs_success_not_penalty():
    s = route_score(0.97, [{"kind": "off_road"}])
    assert s["ds"] == pytest.approx(97.0) and s["penalty"] == 1.0 and not s["success"]
    assert not route_score(0.5, [])["success"]


def test_bad_input():
    with pytest.raises(ValueError, match="route_completion"):
        route_score(1.5, [])
    with pytest.raises(ValueError, match="'red_light'"):
        route_score(1.0, [{"kind": "red_light"}])


def test_aggregate_and_abilities():
    a = {**route_score(1.0, []), "infractions": [], "abilities": ["turning"]}
    b = {**route_score(0.5, [{"kind": "collision_vehicle"}]), "infractions": [{"kind": "collision_vehicle"}], "abilities": ["turning", "merging"]}
    out = aggregate([a, b], ("turning", "merging", "give_way"))
    assert out["driving_score"] == pytest.approx((100 + 30) / 2)
    assert out["success_rate"] == 0.5 and out["route_completion"] == 0.75
    assert out["infractions_per_route"]["collision_vehicle"] == 0.5
    assert out["abilities"]["turning"] == {"num_routes": 2, "success_rate": 0.5}
    assert out["abilities"]["merging"]["success_rate"] == 0.0
    assert out["abilities"]["give_way"] == {"num_routes": 0, "success_rate": None}


def test_the_drive_summary_prints_ds_on_100_and_rc_sr_in_percent():
    from causalvad.sim.drive import format_drive

    driving = {"num_routes": 4, "driving_score": 62.5, "route_completion": 0.8125, "success_rate": 0.25,
               "infractions_per_route": {"collision_vehicle": 0.5},
               "abilities": {"turning": {"num_routes": 2, "success_rate": 0.5}}}
    text = format_drive({"planner": "VAD", "split": "val", "reactive": False, "perturb": None, "driving": driving,
                         "pdms": {"num_frames": 0},
                         "inertia": {"start_rate": 0.75, "false_start_rate": 0.0, "num_routes": 4, "mean_time_to_start_s": 1.2}})
    assert "DS 62.5  RC 81.2 %  SR 25.0 %" in text
    assert "ability success (%): turning 50.0 (2 routes)" in text
    assert "started within 3 s 75.0 % of 4 routes" in text
