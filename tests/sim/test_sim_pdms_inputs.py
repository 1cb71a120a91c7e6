"""What PDMS is fed under each PDMS profile, on hand-built rollouts (straight road along +y)."""

import numpy as np
import pytest

from causalvad.sim.controller import EgoState
from causalvad.sim.pdms import Agents, Rollout, comfort, no_at_fault_collisions, pdm_score
from causalvad.sim.pdms_frames import rollout_of
from causalvad.sim.profile import pdms_rules
from causalvad.sim.roadmap import RoadGeometry
from causalvad.world.agents import CLASS
from causalvad.world.roads import straight_road

DT = 0.1


def turning_states(v=10.0, omega=0.55, n=41):
    """A circle at 10 m/s and 0.55 rad/s: v x omega = 5.5 m/s^2 of lateral acceleration."""
    states = []
    for k in range(n):
        yaw = np.pi / 2 + omega * k * DT
        r = v / omega
        x, y = r * (np.cos(yaw - np.pi / 2) - 1.0), r * np.sin(yaw - np.pi / 2)
        states.append(EgoState(x, y, yaw, v, 0.0, omega))
    return states


def test_lateral_acceleration_input_on_a_turning_rollout():
    states = turning_states()
    navsim = rollout_of(states, DT, "navsim-v1")
    legacy = rollout_of(states, DT, "legacy")
    assert np.all(navsim.lat_accel == 0.0)
    assert legacy.lat_accel == pytest.approx(np.full(41, 5.5))
    # 5.5 m/s^2 is past nuPlan's 4.89 bound: legacy fails comfort on it, NAVSIM's input does not
    # (the yaw rate 0.55 rad/s and the constant |a| keep every other bound).
    c_navsim, ok_navsim = comfort(navsim)
    c_legacy, ok_legacy = comfort(legacy)
    assert c_navsim == 1.0 and all(ok_navsim.values())
    assert c_legacy == 0.0 and not ok_legacy["lat_accel"] and ok_legacy["yaw_rate"]


def straight(n=41, v=10.0, x=1.75, y0=0.0):
    t = np.arange(n) * DT
    return Rollout(np.stack([np.full(n, x), y0 + v * t], 1), np.full(n, np.pi / 2), np.full(n, v), np.zeros(n), np.zeros(n), DT)


def one_agent(xy, yaw, speed, size=(1.9, 4.6, 1.6), label=CLASS["car"]):
    return Agents(np.asarray(xy, float)[None], np.asarray(yaw, float)[None], np.asarray(speed, float)[None],
                  np.array([size]), np.array([label]))


def test_stopped_track_speed_is_read_at_the_first_frame_under_navsim_v1():
    geo = RoadGeometry(straight_road())
    roll = straight(n=11)
    n = 11
    # A car alongside in the next lane, standing at the first frame, then moving at 8 m/s, its box
    # touching the ego's side from step 5 on: stopped_track (at fault) as NAVSIM reads it, an
    # active lateral contact (not at fault: the ego keeps its lane) at the contact step's speed.
    ys = np.concatenate([np.full(5, 40.0), np.arange(5, n) * 1.0 + 0.5])  # beside the ego's box centre
    xy = np.stack([np.full(n, 1.75 + 1.85 / 2 + 1.9 / 2 - 0.05), ys], 1)
    speed = np.concatenate([[0.0], np.full(n - 1, 8.0)])
    agents = one_agent(xy, np.full(n, np.pi / 2), speed, size=(1.9, 3.6, 1.6))  # shorter than the ego: clear of its bumper
    areas = geo.ego_areas(np.zeros((n, 4, 2)) + roll.xy[:, None], roll.xy)  # every corner in its lane
    nc_first, _, rec_first = no_at_fault_collisions(roll, agents, areas, pdms_rules("navsim-v1"))
    nc_contact, _, rec_contact = no_at_fault_collisions(roll, agents, areas, pdms_rules("legacy"))
    assert rec_first[0]["type"] == "stopped_track" and nc_first == 0.0
    assert rec_contact[0]["type"] == "active_lateral" and nc_contact == 1.0


def test_navsim_box_is_an_option_that_sees_a_wider_ego():
    geo = RoadGeometry(straight_road())
    roll = straight()
    route = straight_road().routes["straight"]
    # A parked car whose near side is 0.15 m from the VAD box's side, inside NAVSIM's (0.22 m wider a side).
    x = 1.75 + 1.85 / 2 + 0.15 + 1.9 / 2
    agents = one_agent(np.tile([x, 20.0], (41 + 9, 1)), np.full(50, np.pi / 2), np.zeros(50))
    vad = pdm_score(roll, agents, geo, route, roll, "navsim-v1")
    navsim_box = pdm_score(roll, agents, geo, route, roll, "navsim-v1-box")
    assert vad["nc"] == 1.0 and vad["contacts"] == []
    assert navsim_box["nc"] == 0.0 and navsim_box["contacts"][0]["type"] == "stopped_track"
