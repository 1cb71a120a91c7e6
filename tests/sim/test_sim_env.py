"""The closed loop on the smoke world (raster only, for speed): gymnasium's checker, the
sanity every planner must show, determinism, the reactive agents and the controller."""

import dataclasses
import json

import numpy as np
import pytest

from causalvad.world.config import world_preset

ROUTES = 4


@pytest.fixture(scope="module")
def drives(raster_world):
    from causalvad.sim.drive import run_drive

    return {p: run_drive(raster_world, "val", p, routes=ROUTES, pdms_every_s=2.0) for p in ("expert", "constant-velocity", "always-brake")}


def test_the_env_is_registered_with_gymnasium(raster_world):
    """gymnasium.make builds the env by its id (the module:id form imports causalvad.sim.env), and
    a few planned steps run through the wrappers make adds."""
    import gymnasium

    env = gymnasium.make("causalvad.sim.env:causalvad/DrivingWorld-v0", world=raster_world, split="val", duration_s=20.0)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.zeros((6, 2), dtype=np.float32))
        assert env.observation_space.contains(obs) and np.isfinite(reward) and reward >= 0.0  # on-road progress, m
    assert env.unwrapped.world is raster_world
    assert gymnasium.make("causalvad/DrivingWorld-v0", world="smoke").unwrapped.world == world_preset("smoke")


def test_check_env(raster_world):
    from gymnasium.utils.env_checker import check_env

    from causalvad.sim.env import DrivingEnv

    env = DrivingEnv(raster_world, "val", duration_s=20.0)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.sample.validate() is env.sample and info["token"] == env.sample.token


def test_expert_drives_clean(drives):
    r = drives["expert"]
    assert r["pdms"]["pdms"] >= 0.95 and r["driving"]["driving_score"] >= 95
    assert all(not rec["infractions"] for rec in r["routes"]) and r["driving"]["success_rate"] == 1.0


def test_constant_velocity_is_clearly_worse(drives):
    e, cv = drives["expert"], drives["constant-velocity"]
    assert cv["driving"]["driving_score"] < e["driving"]["driving_score"] - 20
    assert cv["pdms"]["pdms"] < e["pdms"]["pdms"] - 0.05


def test_always_brake_makes_no_progress(drives):
    b = drives["always-brake"]
    assert b["driving"]["route_completion"] < 0.05
    # EP counts the braking distance (about 6 m from 10 m/s) against the expert's ~40 m in 4 s.
    assert b["pdms"]["ep"] < 0.25
    assert all(rec["end"] == "vehicle_blocked" for rec in b["routes"])  # bench2drive: 60 s standing, unpenalised


def test_same_seed_same_drive_json(raster_world, drives):
    from causalvad.sim.drive import run_drive

    again = run_drive(raster_world, "val", "constant-velocity", routes=ROUTES, pdms_every_s=2.0)
    assert json.dumps(again, sort_keys=True) == json.dumps(drives["constant-velocity"], sort_keys=True)


def test_reactive_followers_reproduce_the_log(raster_world):
    """With the expert's log as the ego, the stepped IDM gives the logged followers back."""
    from causalvad.sim.reactive import ReactiveAgents
    from causalvad.sim.routes import draw_route

    for index in range(10):
        route = draw_route(raster_world, "val", index)
        log = route.sim
        followers = [i for i, sp in enumerate(log.tracks.specs) if sp.role == "follower"]
        if followers:
            break
    else:
        pytest.skip("no route with a follower among the first 10")
    agents = ReactiveAgents(log.tracks, route.start_step, route.dt)
    s, d = log.scene.route.project(log.ego.xy)
    for k in range(route.start_step, route.limit_step):
        agents.advance(float(s[k]), float(d[k]), float(log.ego.speed[k]))
    span = slice(route.start_step, route.limit_step)
    np.testing.assert_allclose(agents.tracks.xy[followers, span], log.tracks.xy[followers, span], atol=1e-9)


def test_reactive_expert_is_clean(raster_world):
    from causalvad.sim.drive import run_drive

    r = run_drive(raster_world, "val", "expert", routes=2, reactive=True, pdms_every_s=0)
    assert r["driving"]["driving_score"] >= 95 and r["reactive"] is True


def test_controller_tracks_a_plan():
    from causalvad.sim.controller import EgoState, track

    start = EgoState(0.0, 0.0, np.pi / 2, 10.0)
    plan = np.stack([np.zeros(6), 10 * 0.5 * np.arange(1, 7)], 1)  # straight on at 10 m/s
    states = track(plan, start, 30, 0.1)
    assert states[-1].y == pytest.approx(30.0, abs=0.05) and abs(states[-1].x) < 1e-6
    stop = track(np.zeros((6, 2)), start, 40, 0.1)
    assert stop[-1].speed == 0.0 and stop[-1].y < 8.0
    with pytest.raises(ValueError, match="shape"):
        track(np.zeros((5, 2)), start, 10, 0.1)


def test_bad_env_arguments(raster_world):
    from causalvad.config import ConfigError
    from causalvad.sim.env import DrivingEnv

    with pytest.raises(ValueError, match="replan_hz"):
        DrivingEnv(raster_world, "val", replan_hz=3)
    with pytest.raises(ConfigError, match="nosuch"):
        DrivingEnv(raster_world, "nosuch")
    env = DrivingEnv(raster_world, "val")
    env.reset(options={"route": 0, "duration_s": 20.0})
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full((6, 2), np.nan))


def test_drive_command_writes_json_and_video(tmp_path):
    """`causalvad drive` end to end on a smoke store: DRIVE.json, a GIF, the inertia test."""
    from causalvad.cli import main
    from causalvad.data.fingerprint import world_fingerprint
    from causalvad.world.generate import generate_world

    data = tmp_path / "world"
    cfg = dataclasses.replace(world_preset("smoke"), sensors=("raster",), num_train=20, num_cf=1)
    generate_world(data, cfg, splits=["train", "val"], progress=False, workers=1)
    out = tmp_path / "DRIVE.json"
    rc = main(["drive", "--checkpoint", "expert", "--data", str(data), "--routes", "1", "--duration", "20",
               "--pdms-every", "4", "--video", "1", "--inertia", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["routes"][0]["success"] and result["inertia"]["start_rate"] == 1.0
    assert result["inertia"]["false_start_rate"] == 0.0
    assert result["world_fingerprint"] == world_fingerprint(data)  # what drive-compare checks
    gif = tmp_path / "DRIVE_videos" / "route-val-0000.gif"
    assert gif.exists() and gif.read_bytes()[:3] == b"GIF"
    assert result["profile"]["driving"]["name"] == "bench2drive" and result["profile"]["pdms"]["name"] == "navsim-v1"
    legacy = tmp_path / "LEGACY.json"  # the profiles the command line names are the ones scored and recorded
    assert main(["drive", "--checkpoint", "expert", "--data", str(data), "--routes", "1", "--duration", "20",
                 "--pdms-every", "4", "--profile", "legacy", "--pdms-profile", "navsim-v1-box", "--out", str(legacy), "--quiet"]) == 0
    recorded = json.loads(legacy.read_text())["profile"]
    assert (recorded["driving"]["name"], recorded["pdms"]["name"]) == ("legacy", "navsim-v1-box")
    assert main(["drive", "--checkpoint", str(tmp_path / "nope"), "--data", str(data), "--out", str(out), "--quiet"]) == 1
    assert main(["drive", "--checkpoint", "expert", "--data", str(data), "--out", str(tmp_path / "x.txt")]) == 1


def test_observation_matches_the_world_frame_builder(raster_world):
    """On the expert's log, the windowed render gives the stored sample's inputs (ego status,
    CAN bus, history, boxes, map) at a mid-route key frame and at the hand-over."""
    from causalvad.sim.observe import render_observation
    from causalvad.sim.routes import draw_route
    from causalvad.world.frames import build_frames

    route = draw_route(raster_world, "val", 1)
    log = route.sim
    log_s = log.scene.route.project(log.ego.xy)[0]
    for k in (0, 7):
        step = route.start_step + 5 * k
        ours = render_observation(log, log.ego, log.tracks, step, raster_world, "val", "r", [1], k, log_s)
        ref = build_frames(log, raster_world, "val", 0, "r", k + 1, raster_world.sensors, np.random.SeedSequence(0), first_frame=k)[-1]
        for name in ("ego_status", "can_bus", "ego_history", "ego_pose", "boxes", "velocities", "labels", "map_polylines", "map_labels"):
            np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), atol=1e-9, err_msg=name)
        assert ours.raster.shape == ref.raster.shape


def test_the_progress_bar_names_the_planner_not_its_class(raster_world, capsys):
    from causalvad.sim.drive import progress_label, run_drive
    from causalvad.sim.planners import make_planner

    assert progress_label("runs/vad-s0/") == "vad-s0" and progress_label("ego-mlp") == "ego-mlp"
    planner, _ = make_planner("constant-velocity", None)
    assert progress_label(planner) == type(planner).__name__  # an object with no name of its own
    run_drive(raster_world, "val", planner, routes=1, duration_s=5.0, pdms_every_s=0.0, progress=True, label="VAD-s0")
    err = capsys.readouterr().err
    assert "drive VAD-s0 on val" in err and type(planner).__name__ not in err


def test_a_video_frame_shows_the_running_score_and_marks_infractions(raster_world):
    from matplotlib.figure import Figure

    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.video import COLOURS, frame_score, route_frames, status_text

    crash, off = {"kind": "collision_vehicle", "time_s": 1.0, "xy": [3.0, 4.0]}, {"kind": "off_road", "time_s": 5.0}
    score = frame_score({"route_completion": 0.5, "outside_share": 0.2}, [crash, off], time_s=2.0)
    assert score["ds"] == pytest.approx(100 * 0.5 * 0.6 * 0.8) and score["infractions"] == [crash]  # off-road comes later
    assert frame_score({"route_completion": 0.5, "outside_share": 0.2}, [], 2.0, legacy=True)["ds"] == pytest.approx(50.0)
    assert status_text("r", 2.0, 7.5, score).endswith("DS so far 24.0  RC 50 %  infractions 1, last collision vehicle")
    assert COLOURS["ego"] != COLOURS["trail"] and COLOURS["plan"] not in (COLOURS["ego"], COLOURS["trail"])

    env = DrivingEnv(raster_world, "val", duration_s=5.0)
    env.reset(seed=2)
    for _ in range(3):
        env.step(np.zeros((6, 2), dtype=np.float32))
    t0 = env.plans[0]["step"] * env.route.dt
    env.monitor.infractions.append({"kind": "collision_vehicle", "time_s": t0, "xy": [1.0, 2.0]})
    fig = Figure(figsize=(4.5, 5.4))
    draw, count = route_frames(env, fig)
    artists = draw(count - 1)
    plan_line, marks, title = artists[-3], artists[-2], artists[-1]
    assert count == 3 and "DS so far" in title.get_text() and "infractions 1" in title.get_text()
    assert list(marks.get_xdata()) == [1.0] and plan_line.get_zorder() > artists[len(env.tracks.labels)].get_zorder()
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["ego", "ego trail", "plan (3 s)", "agents", "infraction"]
