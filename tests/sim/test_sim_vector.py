"""Batched closed loop (``sim.vector``): the same DRIVE.json whatever the number of routes in
flight, worker processes, and the serial path's bytes with ``planner_batch=1``."""

import json

import numpy as np
import pytest
import torch


ROUTES = 3


def _bytes(result: dict, drop=("planner_batch",)) -> str:
    return json.dumps({k: v for k, v in result.items() if k not in drop}, sort_keys=True)


@pytest.fixture(scope="module")
def model_planner():
    from causalvad.model import VAD, model_preset
    from causalvad.model.config import with_changes
    from causalvad.sim.planners import ModelPlanner

    torch.manual_seed(0)
    return ModelPlanner(VAD(with_changes(model_preset("smoke"), bev_encoder="raster")).eval())


def test_serial_path_is_the_legacy_loop(raster_world):
    """planner_batch=1 with routes in flight = drive_route + score_route_frames, route by route."""
    from causalvad.sim.drive import round_floats, drive_route, run_drive
    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.pdms import aggregate_pdms
    from causalvad.sim.pdms_frames import score_route_frames
    from causalvad.sim.planners import make_planner
    from causalvad.sim.routes import draw_route

    env = DrivingEnv(raster_world, "val")
    planner, _ = make_planner("constant-velocity", None, env)
    legacy = []
    for i in range(2):
        route = draw_route(raster_world, "val", i)
        rec = drive_route(env, planner, route)
        rec["pdms"] = aggregate_pdms(score_route_frames(route, planner, raster_world, road=env.road))
        legacy.append(rec)
    batched = run_drive(raster_world, "val", "constant-velocity", routes=2, batch=2)
    assert json.dumps(round_floats(legacy), sort_keys=True) == json.dumps(batched["routes"], sort_keys=True)


@pytest.mark.parametrize("spec", ["constant-velocity", "always-brake"])
def test_batch_invariant_planners_give_the_same_bytes(raster_world, spec):
    from causalvad.sim.drive import run_drive

    serial = run_drive(raster_world, "val", spec, routes=ROUTES, batch=1, planner_batch=1)
    batched = run_drive(raster_world, "val", spec, routes=ROUTES, batch=3, planner_batch=8)
    assert _bytes(serial) == _bytes(batched)


def test_learned_planner_same_json_for_every_batch(raster_world, model_planner):
    """A learned planner's forward is not bitwise batch-invariant; with a fixed planner_batch the
    routes in flight do not matter (here 1 and 3, short routes)."""
    from causalvad.sim.drive import run_drive

    one = run_drive(raster_world, "val", model_planner, routes=ROUTES, duration_s=8.0, batch=1, planner_batch=4)
    three = run_drive(raster_world, "val", model_planner, routes=ROUTES, duration_s=8.0, batch=3, planner_batch=4)
    assert _bytes(one, drop=()) == _bytes(three, drop=()) and one["planner_batch"] == 4


def test_plan_batch_slot_and_neighbour_independent(raster_world, model_planner):
    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.planners import Query
    from causalvad.sim.routes import draw_route

    env = DrivingEnv(raster_world, "val")
    samples = []
    for i in range(5):
        env.reset(options={"route_object": draw_route(raster_world, "val", i, 8.0)})
        samples.append(env.sample)
    queries = [Query(s) for s in samples]
    plans, states = model_planner.plan_batch(queries, 3)
    shuffled, _ = model_planner.plan_batch([queries[i] for i in (4, 2, 0, 3, 1)], 3)
    assert plans.shape == (5, 6, 2) and states == [None] * 5
    assert np.array_equal(shuffled, plans[[4, 2, 0, 3, 1]])
    single = np.stack([model_planner.plan_batch([q], 3)[0][0] for q in queries])
    assert np.array_equal(single, plans)
    alone, _ = model_planner.plan_batch(queries[:1], 1)
    assert np.array_equal(alone[0], model_planner(samples[0]))  # size 1 = __call__


def test_inertia_same_for_every_batch(raster_world):
    from causalvad.sim.inertia import run_inertia

    one = run_inertia(raster_world, "constant-velocity", routes=3, batch=1)
    many = run_inertia(raster_world, "constant-velocity", routes=3, batch=3)
    assert json.dumps(one, sort_keys=True) == json.dumps(many, sort_keys=True)


def test_inertia_counts_a_drive_off_before_the_lead_as_a_false_start(raster_world):
    """A planner that ignores the standing lead (plans 3 m/s from the hand-over) "starts" at once:
    the control says so, and it is no start; the expert waits for the lead and starts."""
    from causalvad.sim.inertia import false_start, run_inertia, time_to_start
    from causalvad.sim.planners import AlwaysBrake

    t, v = np.arange(20, 60) / 10.0, np.zeros(40)
    v[t >= 3.2] = 1.0  # lead goes at 3.0 s; the ego passes 0.5 m/s at 3.2 s
    assert not false_start(t, v, 3.0) and time_to_start(t, v, 3.0) == pytest.approx(0.2)
    v[t >= 2.5] = 1.0
    assert false_start(t, v, 3.0) and time_to_start(t, v, 3.0) == pytest.approx(0.0)

    class DriveOff(AlwaysBrake):
        def plan_batch(self, queries, size=1):
            plan = np.stack([np.zeros(6), 1.5 * np.arange(1, 7)], -1)  # 3 m/s straight ahead, ego frame (x right, y forward)
            return np.repeat(plan[None], len(queries), 0), [None] * len(queries)

    off = run_inertia(raster_world, DriveOff(), routes=2)
    assert off["false_start_rate"] == 1.0 and off["start_rate"] == 0.0 and off["mean_time_to_start_s"] is None
    assert all(r["false_start"] and not r["started_within_3s"] for r in off["routes"])
    expert = run_inertia(raster_world, "expert", routes=2)
    assert expert["false_start_rate"] == 0.0 and expert["start_rate"] == 1.0 and expert["mean_time_to_start_s"] > 0


def test_pdms_many_matches_the_drive(raster_world):
    """PDMS alone on the same routes' key frames = the drive's PDMS; a perturbation changes it."""
    from causalvad.sim.drive import run_drive
    from causalvad.sim.pdms import aggregate_pdms
    from causalvad.sim.planners import make_planner
    from causalvad.sim.routes import draw_route
    from causalvad.sim.vector import pdms_many

    drive = run_drive(raster_world, "val", "constant-velocity", routes=ROUTES)
    planner, _ = make_planner("constant-velocity", None)
    routes = [draw_route(raster_world, "val", i) for i in range(ROUTES)]
    frames = pdms_many(raster_world, "val", planner, routes, {"none": None, "x0": {"factor": 0.0}}, batch=2)
    assert aggregate_pdms(frames["none"]) == pytest.approx(drive["pdms"], abs=1e-6)
    assert aggregate_pdms(frames["x0"])["ep"] < aggregate_pdms(frames["none"])["ep"]
    assert planner.perturb is None


@pytest.mark.slow
def test_workers_give_the_same_bytes(raster_world):
    from causalvad.sim.drive import run_drive

    assert _bytes(run_drive(raster_world, "val", "constant-velocity", routes=2, workers=2)) == \
        _bytes(run_drive(raster_world, "val", "constant-velocity", routes=2))


def test_bad_batch_settings(raster_world):
    from causalvad.sim.drive import run_drive

    with pytest.raises(ValueError, match="batch 0"):
        run_drive(raster_world, "val", "constant-velocity", routes=1, batch=0)
    with pytest.raises(ValueError, match="workers"):
        run_drive(raster_world, "val", "constant-velocity", routes=1, workers=0)
