"""The expert through the planner interface and the controller on the route it used to crash on,
and a planner at 0.8x the expert's speed against the two profiles' time rules (smoke world,
raster only)."""

import dataclasses

import numpy as np
import pytest

from causalvad.sim.drive import run_drive
from causalvad.sim.planners import PLANNER_BATCH, expert_plan
from causalvad.world.config import world_preset


@pytest.fixture(scope="module")
def world():
    return dataclasses.replace(world_preset("smoke"), sensors=("raster",))


@pytest.mark.parametrize("profile", ["bench2drive", "legacy"])
def test_expert_completes_the_route_it_crashed_on(world, profile):
    # Seed 7, val route 3: a left turn with a follower; the expert used to brake for the follower
    # closing in from behind and stop, and the replayed follower hit it (active_front, DS 48.7).
    seeded = dataclasses.replace(world, seed=7)
    rec = run_drive(seeded, "val", "expert", routes=1, first_route=3, pdms_every_s=0.0, profile=profile)["routes"][0]
    assert rec["name"] == "route-val-0003"
    assert rec["end"] == "goal" and rec["infractions"] == [] and rec["contacts"] == []
    assert rec["ds"] == 100.0 and rec["success"]


class SlowExpert:
    """The expert's plan at 0.8x its speed (every point 0.8x as far along, the same direction)."""

    def reset(self):
        pass

    def plan_batch(self, queries, size=PLANNER_BATCH):
        return np.stack([0.8 * expert_plan(*q.expert) for q in queries]), [None] * len(queries)


def test_a_planner_at_0_8x_the_expert_speed_arrives_under_bench2drive_not_under_legacy(world):
    b2d = run_drive(world, "val", SlowExpert(), routes=2, pdms_every_s=0.0, duration_s=20.0, profile="bench2drive")
    legacy = run_drive(world, "val", SlowExpert(), routes=2, pdms_every_s=0.0, duration_s=20.0, profile="legacy")
    for r in b2d["routes"]:
        assert r["end"] == "goal" and r["rc"] == 1.0, r["name"]
        assert r["end_time_s"] > 2.0 + 20.0 + 3.0  # slower than the expert's arrival + 3 s indeed
    for r in legacy["routes"]:
        assert r["end"] == "time_limit" and r["rc"] < 0.99, r["name"]
    assert b2d["profile"]["driving"]["name"] == "bench2drive" and legacy["profile"]["driving"]["name"] == "legacy"


def test_a_follower_closing_from_behind_does_not_change_the_expert_plan(world):
    # Route 3 again, the ego held 5.5 m behind its log and 2 m/s slower at 23 s (where the closed
    # loop used to be): the replayed follower closes in from 12 m behind. The expert's plan is the
    # plan it makes without the follower (which its log never saw): no braking for a car behind.
    from causalvad.sim.routes import draw_route
    from causalvad.world.expert import EgoTrack

    route = draw_route(dataclasses.replace(world, seed=7), "val", 3)
    log, path, k = route.sim.ego, route.sim.scene.route, 230
    s_log = path.project(log.xy)[0]
    xy, yaw = path.pose(s_log - 5.5)
    ego = EgoTrack(xy, yaw, np.maximum(log.speed - 2.0, 0.0), log.accel.copy(), log.yaw_rate.copy())
    tracks = route.sim.tracks
    followers = np.array([sp.role == "follower" for sp in tracks.specs])
    assert followers.any()
    with_follower = expert_plan(route, ego, tracks, k)
    without = expert_plan(route, ego, tracks.select(~followers), k)
    np.testing.assert_array_equal(with_follower, without)
    assert np.linalg.norm(without[-1]) > 3.0 * ego.speed[k]  # it keeps driving (>= its speed over 3 s)


def test_controller_tracks_a_braking_plan_at_its_deceleration():
    from causalvad.sim.controller import EgoState, track

    t = 0.5 * np.arange(1, 7)
    s = np.where(t < 2.5, 10.0 * t - 2.0 * t ** 2, 12.5)  # 10 m/s braking at 4 m/s^2 to a stop at 2.5 s
    plan = np.stack([np.zeros(6), s], axis=1)
    states = track(plan, EgoState(0.0, 0.0, np.pi / 2, 10.0), 10, 0.1)
    assert states[10].speed == pytest.approx(6.0, abs=0.4)  # 1 s later: 10 - 4 x 1


def test_controller_cuts_a_planned_right_turn_by_less_than_0_2_m():
    # Plans laid exactly on a 10 m right-turn arc (6 m straight first) at 4 m/s, re-planned every
    # 0.5 s from the tracked state: the tracked path stays within 0.2 m inside the arc (the
    # expert's own look-ahead, 0.6 v + 3 m, cut it by 0.30 m).
    from causalvad.sim.controller import EgoState, track

    radius, v = 10.0, 4.0
    ss = np.linspace(0.0, 6.0 + np.pi * radius, 8000)
    arc = np.where(ss[:, None] <= 6.0, np.stack([np.zeros_like(ss), ss], 1),
                   np.stack([radius - radius * np.cos((ss - 6.0) / radius), 6.0 + radius * np.sin((ss - 6.0) / radius)], 1))
    state, worst = EgoState(0.0, 0.0, np.pi / 2, v), 0.0
    for _ in range(8):
        s0 = ss[np.argmin(np.linalg.norm(arc - state.xy, axis=1))]
        glob = np.stack([arc[min(np.searchsorted(ss, s0 + v * 0.5 * k), len(ss) - 1)] for k in range(1, 7)])
        fwd, right = np.array([np.cos(state.yaw), np.sin(state.yaw)]), np.array([np.sin(state.yaw), -np.cos(state.yaw)])
        plan = np.stack([(glob - state.xy) @ right, (glob - state.xy) @ fwd], 1)
        states = track(plan, state, 5, 0.1)
        worst = max([worst] + [radius - np.linalg.norm(s.xy - np.array([radius, 6.0])) for s in states[1:] if s.y > 6.0])
        state = states[-1]
    assert 0.0 < worst < 0.2
