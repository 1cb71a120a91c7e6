"""PDMS sub-scores on hand-built rollouts whose values are computed by hand (straight road, the
route at x = +1.75 m heading +y, ego yaw pi/2; the ego box front is 0.5 + 4.084/2 = 2.542 m
ahead of its origin)."""

import numpy as np
import pytest

from causalvad.sim.pdms import Agents, Rollout, comfort, ego_progress, pdm_score
from causalvad.sim.roadmap import RoadGeometry
from causalvad.world.agents import CLASS
from causalvad.world.roads import straight_road

DT = 0.1
T = np.arange(41) * DT
FRONT = 0.5 + 4.084 / 2
CAR = (1.95, 4.62, 1.73)


@pytest.fixture(scope="module")
def road():
    r = straight_road()
    return r, RoadGeometry(r), r.routes["straight"]


def rollout(y, x=None, accel=None):
    y = np.asarray(y, float)
    x = np.full_like(y, 1.75) if x is None else np.asarray(x, float)
    speed = np.gradient(y, DT)
    lon = np.zeros_like(y) if accel is None else np.asarray(accel, float)
    return Rollout(np.stack([x, y], 1), np.full_like(y, np.pi / 2), speed, lon, np.zeros_like(y), DT)


def agents(rows):
    """rows: [(xy (S,2), speed (S,), label, size)] -> Agents (yaw pi/2)."""
    if not rows:
        return Agents(np.zeros((0, 50, 2)), np.zeros((0, 50)), np.zeros((0, 50)), np.zeros((0, 3)), np.zeros(0, int))
    return Agents(np.stack([r[0] for r in rows]), np.full((len(rows), len(rows[0][0])), np.pi / 2),
                  np.stack([r[1] for r in rows]), np.array([r[3] for r in rows], float), np.array([r[2] for r in rows]))


def parked(y_centre, label=CLASS["car"], size=CAR, steps=50):
    return (np.tile([1.75, y_centre], (steps, 1)), np.zeros(steps), label, size)


def test_free_drive_scores_one(road):
    _, geo, route = road
    roll = rollout(10 * T)
    s = pdm_score(roll, agents([]), geo, route, roll)
    assert (s["nc"], s["dac"], s["ttc"], s["ep"], s["comfort"], s["pdms"]) == (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    assert s["progress_m"] == pytest.approx(40.0)


def test_collision_with_a_stopped_car_at_a_known_step(road):
    _, geo, route = road
    # Car rear at 30 - 4.62/2 = 27.69 m; the ego front 10 t + 2.542 reaches it at t = 2.5148 s,
    # so the first touching state is step 26 (t = 2.6 s). A stopped track: at fault, NC = 0.
    roll = rollout(10 * T)
    s = pdm_score(roll, agents([parked(30.0)]), geo, route, roll)
    assert s["nc"] == 0.0 and s["pdms"] == 0.0
    assert s["collision_time_s"] == pytest.approx(2.6)
    assert s["contacts"][0]["type"] == "stopped_track"


def test_collision_with_a_static_object_halves(road):
    _, geo, route = road
    # A cone: NC 0.5; TTC sees it ahead -> 0; EP = 1 (the reference hits it too: its progress is
    # weighed by its own NC 0.5, 40 x 0.5 = 20 m = ours); C = 1. PDMS = 0.5 x (0 + 5 + 2) / 12.
    roll = rollout(10 * T)
    s = pdm_score(roll, agents([parked(30.0, CLASS["traffic_cone"], (0.41, 0.41, 1.07))]), geo, route, roll)
    assert (s["nc"], s["ttc"], s["ep"], s["comfort"]) == (0.5, 0.0, 1.0, 1.0)
    assert s["pdms"] == pytest.approx(0.5 * 7 / 12)


def test_rear_ended_is_not_at_fault(road):
    _, geo, route = road
    roll = rollout(5 * T)  # 5 m/s
    chaser_y = -8.0 + 10 * np.arange(50) * DT  # 10 m/s from 8 m behind: hits the ego's rear
    chaser = (np.stack([np.full(50, 1.75), chaser_y], 1), np.full(50, 10.0), CLASS["car"], CAR)
    s = pdm_score(roll, agents([chaser]), geo, route, roll)
    assert s["contacts"] and s["contacts"][0]["type"] == "active_rear"
    assert s["nc"] == 1.0


def test_off_road_excursion(road):
    _, geo, route = road
    # x ramps from 1.75 to 11.75 m: a corner (x + 0.925) passes the curb at 7 m at x = 6.075 m,
    # t = 1.73 s -> step 18 is the first state off the road. DAC = 0, so PDMS = 0.
    x = 1.75 + 2.5 * T
    roll = rollout(10 * T, x=x)
    s = pdm_score(roll, agents([]), geo, route, roll)
    assert s["dac"] == 0.0 and s["pdms"] == 0.0
    from causalvad.sim.collisions import ego_corners

    areas = geo.ego_areas(ego_corners(roll.xy, roll.yaw), roll.xy)
    assert int(np.argmax(areas["non_drivable"])) == 18


def test_comfort_violation_by_acceleration(road):
    _, geo, route = road
    # 3 m/s^2 > 2.40: C = 0, the rest 1 (the reference is the same rollout): PDMS = 10 / 12.
    y = 5 * T + 1.5 * T ** 2
    roll = rollout(y, accel=np.full(41, 3.0))
    s = pdm_score(roll, agents([]), geo, route, roll)
    assert s["comfort"] == 0.0 and not s["comfort_bounds"]["lon_accel"] and s["comfort_bounds"]["yaw_rate"]
    assert s["pdms"] == pytest.approx(10 / 12)
    ok, _ = comfort(rollout(y, accel=np.full(41, 2.0)))
    assert ok == 1.0


def test_comfort_violation_by_yaw_rate():
    yaw = np.pi / 2 + 1.0 * T  # 1.0 rad/s > 0.95
    roll = Rollout(np.zeros((41, 2)), yaw, np.full(41, 5.0), np.zeros(41), np.zeros(41), DT)
    c, bounds = comfort(roll)
    assert c == 0.0 and not bounds["yaw_rate"] and bounds["yaw_accel"]


def test_time_to_collision(road):
    _, geo, route = road
    # A parked car whose rear is 47 m ahead: never touched in 4 s (front reaches 42.54 m), but at
    # step 36 (t = 3.6 s) the box pushed 0.9 s ahead (9 m) reaches it: TTC = 0. PDMS = 7 / 12.
    roll = rollout(10 * T)
    s = pdm_score(roll, agents([parked(47.0 + CAR[1] / 2)]), geo, route, roll)
    assert (s["nc"], s["ttc"]) == (1.0, 0.0)
    assert s["ttc_time_s"] == pytest.approx(3.6)
    assert s["pdms"] == pytest.approx(7 / 12)


def test_ego_progress_normalisation(road):
    _, geo, route = road
    slow, fast = rollout(5 * T), rollout(10 * T)
    s = pdm_score(slow, agents([]), geo, route, fast)
    assert s["ep"] == pytest.approx(0.5)
    assert s["pdms"] == pytest.approx((5 + 2.5 + 2) / 12)
    assert ego_progress(3.0, 1.0, 4.0) == 1.0  # both under 5 m
    assert ego_progress(3.0, 0.0, 4.0) == 0.0
    assert ego_progress(50.0, 1.0, 40.0) == 1.0


def test_bad_rollout_names_the_field(road):
    _, geo, route = road
    roll = rollout(10 * T)
    bad = Rollout(roll.xy, roll.yaw, roll.speed[:-1], roll.lon_accel, roll.lat_accel, DT)
    with pytest.raises(ValueError, match="'speed'"):
        pdm_score(bad, agents([]), geo, route, roll)
