"""The closed-loop metric profiles, rule by rule, on a hand-built route: a straight road along
+y, the ego's route the right lane (x = +1.75 m), no agents unless a test places one; the ego
is stepped through ``InfractionMonitor`` with hand-made states, so every number below is
computed by hand (10 Hz steps, 1 m of progress per step at 10 m/s)."""

import dataclasses

import numpy as np
import pytest

from causalvad.errors import ConfigError
from causalvad.sim.controller import EgoState
from causalvad.sim.driving_score import route_score
from causalvad.sim.infractions import InfractionMonitor
from causalvad.sim.profile import DrivingRules, driving_rules, pdms_rules
from causalvad.sim.roadmap import RoadGeometry
from causalvad.sim.routes import make_route
from causalvad.world.agents import CLASS, Tracks
from causalvad.world.config import world_preset
from causalvad.world.latents import draw_latents
from causalvad.world.roads import straight_road
from causalvad.world.scenario import Scene
from causalvad.world.simulate import run_scene

DT = 0.1
CRUISE = 10.0
DURATION_S = 20.0  # the expert's 20 s at 10 m/s: a 200 m route
SLACK_S = 70.0  # the log runs this long past the goal, so 61 s of standing fit
X_LANE = 1.75  # the route's lane centre


@pytest.fixture(scope="module")
def scene_log():
    cfg = world_preset("smoke")
    rng = np.random.default_rng(0)
    total = 2.0 + DURATION_S + SLACK_S + 3.0
    steps = int(round(total / DT)) + 1
    latents = dataclasses.replace(draw_latents(rng, cfg, "val", 11), road_type="straight", maneuver="straight", arms=(),
                                  midblock_crosswalk=False)
    road = straight_road()
    scene = Scene(latents, road, road.routes["straight"], 40.0, CRUISE, CRUISE, steps, DT, specs=[], followers=[])
    return run_scene(scene, cfg.collision_margin)


def route_under(sim, name: str):
    route = make_route(sim, "hand-built", "val", 0, DURATION_S, [0], time_slack_s=SLACK_S, min_duration_s=1.0,
                       rules=driving_rules(name))
    assert route is not None
    return route


def ego_y0(route) -> float:
    return float(route.sim.ego.xy[route.start_step, 1])


def drive(route, states, tracks=None):
    """Step a monitor through [(x, y, yaw, speed)] from the hand-over -> (monitor, its route score)."""
    mon = InfractionMonitor(route, RoadGeometry(route.sim.scene.road))
    tracks = tracks if tracks is not None else route.sim.tracks
    for i, (x, y, yaw, v) in enumerate(states):
        mon.update(route.start_step + 1 + i, EgoState(x, y, yaw, v), tracks)
        if mon.ended is not None:
            break
    legacy = route.rules.off_road == "box_corner"
    return mon, route_score(mon.route_completion, mon.infractions, 0.0 if legacy else mon.outside_share)


def stand_then_go(route, stand_s: float):
    """Stand at the start for ``stand_s`` s, then drive the lane at 10 m/s past the goal."""
    y0 = ego_y0(route)
    n = int(round(stand_s / DT))
    states = [(X_LANE, y0, np.pi / 2, 0.0)] * n
    states += [(X_LANE, y0 + (i + 1) * 1.0, np.pi / 2, CRUISE) for i in range(int(route.length_m) + 5)]
    return states


# -- the time rules ------------------------------------------------------------------------------


def test_standing_20_s_is_neither_penalised_nor_ended_under_bench2drive(scene_log):
    mon, score = drive(route_under(scene_log, "bench2drive"), stand_then_go(route_under(scene_log, "bench2drive"), 20.0))
    assert mon.ended == "goal" and mon.infractions == []
    assert score == {"ds": 100.0, "rc": 1.0, "penalty": 1.0, "success": True}
    # The legacy rule ends the same drive after 10 s standing, penalised 0.7 at RC 0.
    mon, score = drive(route_under(scene_log, "legacy"), stand_then_go(route_under(scene_log, "legacy"), 20.0))
    assert mon.ended == "scenario_timeout" and score["ds"] == 0.0 and score["penalty"] == pytest.approx(0.7)


def test_standing_61_s_ends_the_route_unpenalised(scene_log):
    route = route_under(scene_log, "bench2drive")
    mon, score = drive(route, stand_then_go(route, 61.0))
    assert mon.ended == "vehicle_blocked"
    # Ended at the first step more than 60 s after the last moving state (the hand-over at 2 s).
    assert mon.infractions == [{"kind": "vehicle_blocked", "time_s": 62.1, "xy": [X_LANE, round(ego_y0(route), 2)]}]
    assert score["penalty"] == 1.0 and score["rc"] == 0.0 and not score["success"]


def test_bench2drive_clock_is_300_s_plus_progress_over_a_tenth_of_the_speed_limit(scene_log):
    route = dataclasses.replace(route_under(scene_log, "bench2drive"), rules=DrivingRules(min_timeout_s=3.0))
    # 3 s + 10 m / (0.1 x 10 m/s) = 13 s after the hand-over once 10 m are driven; the ego crawls
    # 1 m per second-step-block, so the clock fires at the first step past its limit.
    y0 = ego_y0(route)
    states = [(X_LANE, y0 + min(i + 1, 10) * 1.0, np.pi / 2, 1.0) for i in range(200)]
    mon, score = drive(route, states)
    assert route.speed_limit == pytest.approx(CRUISE)
    assert mon.ended == "route_timeout" and mon.infractions[-1]["time_s"] == pytest.approx(2.0 + 13.1)
    assert score["penalty"] == 1.0 and score["rc"] == pytest.approx(10.0 / route.length_m)


def test_route_limits_legacy_at_arrival_plus_5_s_bench2drive_at_the_log_end(scene_log):
    legacy = make_route(scene_log, "r", "val", 0, DURATION_S, [0], min_duration_s=1.0, rules=driving_rules("legacy"))
    b2d = route_under(scene_log, "bench2drive")
    assert legacy.limit_step - legacy.goal_step == 50
    assert b2d.limit_step == b2d.goal_step + int(round(SLACK_S / DT))


# -- contacts ------------------------------------------------------------------------------------


def chaser_tracks(route, hit_steps: range):
    """One car driving in the ego's lane, its box touching the ego's rear bumper at ``hit_steps``
    (the ego at 10 m/s from the hand-over) and 10 m behind otherwise."""
    from causalvad.world.agents import AgentSpec

    steps = route.sim.ego.xy.shape[0]
    y0 = ego_y0(route)
    k = np.arange(steps) - route.start_step
    ego_y = y0 + np.maximum(k, 0) * 1.0
    gap = np.where(np.isin(np.arange(steps), list(hit_steps)), 0.5 + 4.6 / 2 - 0.2, 12.0)  # rear at -1.54 m of the origin
    xy = np.stack([np.full(steps, X_LANE), ego_y - gap], axis=1)[None]
    size = np.array([[1.9, 4.6, 1.6]])
    spec = AgentSpec(CLASS["car"], (1.9, 4.6, 1.6), "follower")
    return Tracks(xy, np.full((1, steps), np.pi / 2), np.full((1, steps), 11.0), np.zeros((1, steps)), np.zeros((1, steps)),
                  size, np.array([CLASS["car"]]), np.array([0.5]), [spec])


def lane_drive(route, n=None):
    y0 = ego_y0(route)
    n = n or int(route.length_m) + 5
    return [(X_LANE, y0 + (i + 1) * 1.0, np.pi / 2, CRUISE) for i in range(n)]


def test_a_contact_not_at_fault_counts_under_bench2drive_not_under_the_at_fault_filter(scene_log):
    for name, counted in (("bench2drive", 1), ("legacy", 0)):
        route = route_under(scene_log, name)
        tracks = chaser_tracks(route, range(route.start_step + 30, route.start_step + 34))  # 0.4 s of contact
        mon, score = drive(route, lane_drive(route), tracks)
        assert [c["type"] for c in mon.contacts] == ["active_rear"] * 4 and not any(c["at_fault"] for c in mon.contacts)
        hits = [i for i in mon.infractions if i["kind"] == "collision_vehicle"]
        assert len(hits) == counted, name  # bench2drive: one, the repeats within 5 s / 5 m dropped
        assert score["ds"] == pytest.approx(100.0 * 0.6 ** counted)


def test_bench2drive_counts_the_same_agent_again_after_5_s_and_5_m(scene_log):
    route = route_under(scene_log, "bench2drive")
    s = route.start_step
    tracks = chaser_tracks(route, [s + 20, s + 21, s + 80])  # 6 s and 60 m later
    mon, _ = drive(route, lane_drive(route), tracks)
    assert [i["time_s"] for i in mon.infractions if i["kind"] == "collision_vehicle"] == [4.0, 10.0]


def test_bench2drive_ignores_a_contact_below_0_1_m_s(scene_log):
    route = route_under(scene_log, "bench2drive")
    tracks = chaser_tracks(route, [route.start_step + 1])
    y0 = ego_y0(route)
    mon, _ = drive(route, [(X_LANE, y0 + 1.0, np.pi / 2, 0.05)], tracks)
    assert len(mon.contacts) == 1 and not mon.contacts[0]["counted"] and mon.infractions == []


# -- off-road and wrong direction ---------------------------------------------------------------


def excursion(route, x_out: float, first: int, last: int):
    """The lane at 10 m/s, at x = ``x_out`` for the steps first..last-1 (1 m each)."""
    return [(x_out if first <= i < last else X_LANE, y, yaw, v) for i, (_, y, yaw, v) in enumerate(lane_drive(route))]


def test_off_road_keeps_rc_and_scales_the_penalty_under_bench2drive(scene_log):
    route = route_under(scene_log, "bench2drive")
    length = route.length_m
    # Centre at x = 8.6: 1.6 m beyond the curb (7 m), more than the 0.5 m margin; 40 steps of 1 m.
    mon, score = drive(route, excursion(route, 8.6, 50, 90))
    assert mon.ended == "goal" and [i["kind"] for i in mon.infractions] == ["off_road"]
    assert mon.outside_m == pytest.approx(40.0)
    assert score["rc"] == 1.0 and score["ds"] == pytest.approx(100.0 * (1 - 40.0 / length))
    # 0.4 m beyond the curb is within the margin: not outside.
    mon, score = drive(route, excursion(route, 7.4, 50, 90))
    assert mon.infractions == [] and score["ds"] == 100.0


def test_off_road_under_legacy_leaves_that_progress_out_of_rc_unpenalised(scene_log):
    route = route_under(scene_log, "legacy")
    mon, score = drive(route, excursion(route, 7.4, 50, 90))  # a box corner (x + 0.925) beyond the curb
    assert [i["kind"] for i in mon.infractions] == ["off_road"]
    assert score["rc"] == pytest.approx(1 - 40.0 / route.length_m) and score["penalty"] == 1.0


def test_wrong_direction_lane_counts_towards_the_outside_share(scene_log):
    route = route_under(scene_log, "bench2drive")
    mon, score = drive(route, excursion(route, -1.75, 10, 30))  # the oncoming lane, heading +y
    assert [i["kind"] for i in mon.infractions] == ["wrong_direction"]
    assert mon.outside_m == pytest.approx(20.0) and score["ds"] == pytest.approx(100.0 * (1 - 20.0 / route.length_m))
    mon, _ = drive(route_under(scene_log, "legacy"), excursion(route, -1.75, 10, 30))
    assert mon.infractions == []  # legacy never looks


# -- presets ------------------------------------------------------------------------------------


def test_presets_and_clear_errors():
    assert driving_rules().name == "bench2drive" and pdms_rules().name == "navsim-v1"
    assert pdms_rules("navsim-v1-box").box == (5.176, 2.297, 1.461)
    with pytest.raises(ConfigError, match="unknown driving profile 'carla'"):
        driving_rules("carla")
    with pytest.raises(ConfigError, match="collisions='sometimes'"):
        driving_rules(DrivingRules(collisions="sometimes"))
    with pytest.raises(ConfigError, match="blocked_s=0"):
        driving_rules(DrivingRules(blocked_s=0))


def test_drive_compare_refuses_runs_scored_under_different_profiles(tmp_path):
    from causalvad.sim.compare import check_paired

    routes = [{"name": "route-val-0000", "ds": 100.0, "rc": 1.0, "success": True, "infractions": []}]
    old = {"split": "val", "routes": routes}  # written before profiles: legacy
    new = {**old, "profile": {"driving": {"name": "bench2drive"}, "pdms": {"name": "navsim-v1"}}}
    assert check_paired({"a": [(tmp_path / "a.json", old)], "b": [(tmp_path / "b.json", dict(old))]}) == 1
    with pytest.raises(ValueError, match="field 'profile' differs"):
        check_paired({"a": [(tmp_path / "a.json", old)], "b": [(tmp_path / "b.json", new)]})
