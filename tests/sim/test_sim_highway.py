"""highway-env as an external closed-loop host (issue 15): the adapter against hand-checked
states, determinism per seed, and a scripted brake. Skipped when the [highway] extra is missing."""

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("highway_env", reason="highway-env is not installed: it is the [highway] extra "
                                          "(pip install -e '.[highway]'); `make venv` installs it")

from causalvad.geometry import grid_centres  # noqa: E402
from causalvad.world.config import WorldConfig  # noqa: E402
from causalvad.world.expert import EGO_CENTRE_AHEAD  # noqa: E402


@pytest.fixture(scope="module")
def world():
    """The default sensor model without noise or dropout, so raster cells can be checked by hand."""
    return dataclasses.replace(WorldConfig(), sensors=("raster",), raster_noise=0.0, raster_dropout=0.0)


def _episode(env_id, world, seed=0, **reset):
    from causalvad.sim.highway.episode import HighwayEpisode

    ep = HighwayEpisode(env_id, world)
    ep.reset(seed, **reset)
    return ep


def _place(ep, others):
    """Replace every other vehicle by hand-placed ones [(hw position, hw heading, speed)] and
    re-render the current observation."""
    from highway_env.vehicle.kinematics import Vehicle

    road = ep.env.road
    road.vehicles = [ep.ego] + [Vehicle(road, np.array(p, float), heading=h, speed=v) for p, h, v in others]
    road.objects = []
    ep.observer.prev_pose = {}
    ep.observer.obs_index -= 1
    return ep.observer.render(ep.step_index, ep.dt)


def _cell(world, x, y):
    ys, xs = grid_centres(world.raster_height, world.raster_width)
    return int(np.argmin(np.abs(ys - y))), int(np.argmin(np.abs(xs - x)))


def test_vehicle_ahead_and_left_land_in_boxes_and_raster(world):
    ep = _episode("highway-v0", world)
    ego = ep.ego
    assert ego.heading == 0.0  # eastbound: highway-env's +x; its +y (south) is the ego's right
    origin = ego.position - np.array([EGO_CENTRE_AHEAD, 0.0])  # our ego origin, 0.5 m behind its box centre
    s = _place(ep, [(origin + [10.0, 0.0], 0.0, 4.0),      # 10 m ahead in the ego's lane
                    (origin + [20.0, -4.0], 0.1, 20.0)])   # one lane to the left (north), heading 0.1 rad clockwise
    order = np.argsort(s.boxes[:, 1])
    ahead, left = s.boxes[order[0]], s.boxes[order[1]]
    np.testing.assert_allclose(ahead[[0, 1, 3, 4, 6]], [0.0, 10.0, 2.0, 5.0, np.pi / 2], atol=1e-9)
    np.testing.assert_allclose(left[[0, 1, 6]], [-4.0, 20.0, np.pi / 2 - 0.1], atol=1e-9)  # clockwise = towards +x
    np.testing.assert_allclose(s.velocities[order[0]], [0.0, 4.0], atol=1e-9)
    np.testing.assert_allclose(s.velocities[order[1]], [20 * np.sin(0.1), 20 * np.cos(0.1)], atol=1e-9)
    assert s.labels.tolist() == [0, 0]  # cars
    occ, height = s.raster[0], s.raster[1]
    assert occ[_cell(world, 0.0, 10.0)] == 1.0 and occ[_cell(world, -4.0, 20.0)] == 1.0
    assert height[_cell(world, 0.0, 10.0)] == pytest.approx(1.73, abs=1 / 64)
    assert occ[_cell(world, 0.0, 6.0)] == 0.5  # the motion cue: 2 m behind it, where it was 0.5 s ago
    assert occ[_cell(world, 4.0, 10.0)] == 0.0  # nothing in the lane to the right


def test_lane_lines_become_polylines_at_the_lane_offsets(world):
    ep = _episode("highway-v0", world)
    s = _place(ep, [])  # no car over a line
    y_ego = ep.ego.position[1]  # lanes at highway-env y = 0, 4, 8, 12; their sides at y = -2 ... 14
    expected = sorted((x, lab) for x, lab in [(-2 - y_ego, 2), (2 - y_ego, 0), (6 - y_ego, 0), (10 - y_ego, 0), (14 - y_ego, 2)]
                      if abs(x) <= 15)
    got = sorted((round(float(p[:, 0].mean()), 6), int(lab)) for p, lab in zip(s.map_polylines, s.map_labels))
    assert got == [(pytest.approx(x, abs=1e-6), lab) for x, lab in expected]
    for p in s.map_polylines:  # straight lines along the road across the whole range
        assert np.ptp(p[:, 0]) < 1e-6 and p[0, 1] == pytest.approx(-30.0) and p[-1, 1] == pytest.approx(30.0)
    inten, height = s.raster[2], s.raster[1]
    assert inten[_cell(world, 2 - y_ego, -20.0)] == pytest.approx(0.8, abs=1 / 64)  # divider paint
    assert height[_cell(world, 14 - y_ego, -20.0)] == pytest.approx(0.15, abs=1 / 64)  # curb


def test_intersection_lines_rotate_with_the_ego_and_the_route_turns_left(world):
    ep = _episode("intersection-v1", world)
    s = ep.sample
    assert ep.ego.lane_index[:2] == ("o0", "ir0") and ep.ego.heading == pytest.approx(-np.pi / 2)  # northbound
    assert s.ego_pose[2] == pytest.approx(np.pi / 2)  # north is +Y in our right-handed frame
    behind = [(float(p[0, 0]), int(lab)) for p, lab in zip(s.map_polylines, s.map_labels) if p[:, 1].min() < -25]
    assert (pytest.approx(-2.0, abs=1e-6), 0) in behind  # centre line (highway-env x = 0) on the left
    assert (pytest.approx(2.0, abs=1e-6), 2) in behind   # road edge (x = 4) on the right
    from causalvad.sim.highway.episode import maneuver_of

    assert maneuver_of(ep.route) == "left"  # to o1, the west exit, highway-env's default destination
    commands = []
    for _ in range(6):
        commands.append(ep.step(np.stack([np.zeros(6), 5.0 * np.arange(1, 7)], axis=1)).command)
    assert 1 in commands and 0 not in commands  # told "left" on the approach, never "right"


def test_ego_speed_lands_in_ego_status_and_can_bus(world):
    ep = _episode("highway-v0", world, ego_speed=7.0)
    s = ep.sample
    np.testing.assert_allclose(s.ego_status, [0.0, 7.0, 0.0, 0.0, 0.0], atol=1e-9)
    assert s.can_bus[13] == pytest.approx(7.0) and s.can_bus[16] == pytest.approx(0.0)
    np.testing.assert_allclose(s.can_bus[0:2], 0.0)  # no previous key frame at the start
    np.testing.assert_allclose(s.ego_history[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(s.ego_history[:, 1], -7.0 * 0.5 * np.arange(4, 0, -1), atol=1e-9)
    plan = np.stack([np.zeros(6), 3.5 * np.arange(1, 7)], axis=1)  # keep 7 m/s straight ahead
    s2 = ep.step(plan)
    assert s2.ego_status[1] == pytest.approx(7.0, abs=0.05) and s2.can_bus[13] == pytest.approx(s2.ego_status[1])
    assert s2.can_bus[0] == pytest.approx(3.5, abs=0.05) and abs(s2.can_bus[1]) < 1e-6  # 3.5 m east in 0.5 s
    np.testing.assert_allclose(s2.ego_history[-1], [0.0, -3.5], atol=0.05)
    assert ep.ego.speed == pytest.approx(s2.ego_status[1])  # highway-env's ego carries our state


def test_brake_to_stop_makes_no_progress_and_no_collision(world):
    from causalvad.sim.highway.drive import drive_episode
    from causalvad.sim.highway.episode import HighwayEpisode
    from causalvad.sim.planners import AlwaysBrake

    ep = HighwayEpisode("intersection-v1", world)
    ep.reset(0, ego_speed=0.0)
    while ep.ended is None:
        ep.step(AlwaysBrake()(ep.sample))
    rec = ep.record()
    assert rec["progress_m"] == 0.0 and rec["rc"] == 0.0 and not rec["collision"] and rec["ds"] == 0.0
    assert rec["end"] == "scenario_timeout" and not rec["success"]
    # From highway-env's own 10 m/s: 8 m/s^2 at first, then the speed loop's softer -1.2 v per
    # re-plan (sim.controller, the world's always-brake too): about 8 m, then standing.
    moving = drive_episode(ep, AlwaysBrake(), seed=0, index=0)
    assert not moving["collision"] and 6.0 < moving["progress_m"] < 10.0 and moving["rc"] < 0.15
    assert moving["end"] == "scenario_timeout"


def test_same_seed_same_drive_json_whatever_ran_before(world):
    from highway_env.vehicle.behavior import IDMVehicle

    from causalvad.sim.highway.drive import run_highway_drive

    first = run_highway_drive(world, "merge-v0", "constant-velocity", episodes=2)
    IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MIN = 7.0, -3.0  # what intersection-v1's reset leaves behind
    again = run_highway_drive(world, "merge-v0", "constant-velocity", episodes=2)
    assert json.dumps(first, sort_keys=True) == json.dumps(again, sort_keys=True)
    assert first["split"] == "highway:merge-v0" and first["highway"]["seeds"] == [0, 1]
    assert set(first["routes"][0]) >= {"rc", "ds", "penalty", "success", "infractions", "collision", "arrived", "progress_m"}


def test_same_seed_same_rasters(world):
    a, b = _episode("roundabout-v0", world, seed=3), _episode("roundabout-v0", world, seed=3)
    c = _episode("roundabout-v0", world, seed=4)
    positions = lambda ep: np.array([v.position for v in ep.env.road.vehicles])  # noqa: E731
    assert np.array_equal(positions(a), positions(b)) and not np.array_equal(positions(a), positions(c))
    for _ in range(3):
        plan = np.stack([np.zeros(6), 4.0 * np.arange(1, 7)], axis=1)
        sa, sb = a.step(plan), b.step(plan)
        assert np.array_equal(sa.raster, sb.raster) and np.array_equal(sa.boxes, sb.boxes)


def test_cli_names_a_bad_environment(tmp_path, capsys):
    from causalvad.cli import main

    rc = main(["drive", "--sim", "highway:parking-v0", "--checkpoint", "constant-velocity", "--data", str(tmp_path),
               "--out", str(tmp_path / "d.json")])
    assert rc == 1 and "intersection-v1" in capsys.readouterr().err


def test_highway_table_repeats_blind_planners_and_resumes_from_its_drives(world, tmp_path, monkeypatch):
    """Rows per (env, perturbation, planner); always-brake reads no ego status, so its x0 row is its
    unperturbed drive; a second call reads every drive back, and a drive made for other episode
    seeds is driven again."""
    from causalvad.sim.highway import table as table_module
    from causalvad.sim.highway.table import highway_table

    planners = {"CV": [(0, "constant-velocity")], "brake": [(0, "always-brake")]}
    out = tmp_path / "hw" / "HIGHWAY.json"
    table = highway_table(planners, 1, out, envs=("merge-v0",), perturbs=(None, {"factor": 0.0}))
    assert [(r["env"], r["perturb"], r["planner"]) for r in table["rows"]] == [
        ("merge-v0", "none", "CV"), ("merge-v0", "none", "brake"), ("merge-v0", "x0", "CV"), ("merge-v0", "x0", "brake")]
    brake = [r for r in table["rows"] if r["planner"] == "brake"]
    assert brake[0]["per_seed"] == brake[1]["per_seed"]
    assert sorted(p.name for p in (tmp_path / "hw" / "HIGHWAY_drives").iterdir()) == [
        "brake-s0-merge-v0-none.json", "cv-s0-merge-v0-none.json", "cv-s0-merge-v0-x0.json"]
    assert out.with_suffix(".md").read_text().startswith("| env | ego velocity | planner | DS |")

    real = table_module.run_highway_drive
    monkeypatch.setattr(table_module, "run_highway_drive", lambda *a, **k: pytest.fail("drove although its DRIVE.json exists"))
    again = highway_table(planners, 1, out, envs=("merge-v0",), perturbs=(None, {"factor": 0.0}))
    assert json.dumps(again, sort_keys=True) == json.dumps(table, sort_keys=True)

    driven = []
    monkeypatch.setattr(table_module, "run_highway_drive", lambda *a, **k: driven.append(k["first_episode"]) or real(*a, **k))
    highway_table({"CV": [(0, "constant-velocity")]}, 1, out, envs=("merge-v0",), perturbs=(None,), first_episode=1)
    assert driven == [1]  # the cached drive holds episode 0, not 1


def test_highway_envs_end_short_of_the_goal_is_no_arrival(world, monkeypatch):
    """highway-env may end an episode as its own 'arrival' (its has_arrived reads the nearest lane)
    with the car off its route: only the ego's progress along the route counts as arrival."""
    ep = _episode("intersection-v1", world)
    step = ep.env.step

    def ends_now(action):
        obs, reward, _, truncated, info = step(action)
        return obs, reward, True, truncated, info

    monkeypatch.setattr(ep.env, "step", ends_now)
    ep.step(np.zeros((6, 2)))  # standing at the start: highway-env says the episode is over
    rec = ep.record()
    assert ep.ended == "env_terminated" and not rec["arrived"] and not rec["success"]
    assert rec["progress_m"] < 5.0


def test_an_episode_video_shows_the_running_score(world, tmp_path):
    """A highway-env GIF is written with the world video's legend and status line."""
    from causalvad.sim.highway.drive import run_highway_drive

    result = run_highway_drive(world, "merge-v0", "constant-velocity", episodes=1, video=1, video_dir=tmp_path)
    gif = tmp_path / f"{result['routes'][0]['name']}.gif"
    assert gif.read_bytes()[:3] == b"GIF" and result["routes"][0]["video"] == str(gif)
