"""The world's pieces in isolation: frames, paths, expert, collision check, raster, cameras, latents."""

import numpy as np
import pytest
import shapely

from causalvad.config import ConfigError, apply_overrides
from causalvad.geometry import box_corners, command_from_future
from causalvad.world.agents import CLASS, SIZES, AgentSpec, simulate_agents
from causalvad.world.cameras import camera_rig
from causalvad.world.collision import colliding_agents
from causalvad.world.config import KNOBS, WorldConfig, world_preset
from causalvad.world.expert import EGO_FRONT, simulate_expert
from causalvad.world.frames import EgoFrame
from causalvad.world.paths import Path
from causalvad.world.raster import _densify, render_raster
from causalvad.world.roads import junction_road, straight_road
from causalvad.world.latents import draw_latents


def test_command_rule_hand_values():
    fut = np.zeros((6, 2))
    fut[:, 1] = np.arange(1, 7)
    for x, expected in [(2.0, 0), (5.0, 0), (-2.0, 1), (-7.0, 1), (1.99, 2), (-1.99, 2), (0.0, 2)]:
        f = fut.copy()
        f[-1, 0] = x
        assert command_from_future(f) == expected


def test_ego_frame_conventions():
    # The ego at (10, 5) heading +y (yaw pi/2): a car ahead driving along +y has yaw pi/2 and
    # positive y; a point 3 m to the ego's right has x = +3.
    frame = EgoFrame(np.array([10.0, 5.0]), np.pi / 2)
    assert np.allclose(frame.points(np.array([10.0, 15.0])), [0.0, 10.0])
    assert np.allclose(frame.points(np.array([13.0, 5.0])), [3.0, 0.0])
    assert np.isclose(frame.angles(np.pi / 2), np.pi / 2)
    # Heading east (yaw 0): forward is +x global, the right is -y global.
    frame = EgoFrame(np.array([0.0, 0.0]), 0.0)
    assert np.allclose(frame.points(np.array([4.0, 0.0])), [0.0, 4.0])
    assert np.allclose(frame.points(np.array([0.0, -2.0])), [2.0, 0.0])
    assert np.isclose(frame.angles(0.0), np.pi / 2)
    assert np.isclose(frame.angles(-np.pi / 2), 0.0)  # driving to the ego's right


def test_path_pose_and_projection():
    path = Path(np.array([[0.0, 0.0], [0.0, 100.0]]))
    xy, yaw = path.pose(np.array([10.0, 120.0]), np.array([1.0, 0.0]))
    assert np.allclose(xy, [[-1.0, 10.0], [0.0, 120.0]])  # d is to the left of +y: -x
    assert np.allclose(yaw, np.pi / 2)
    s, d = path.project(np.array([[2.0, 30.0]]))
    assert np.allclose(s, 30.0) and np.allclose(d, -2.0)


def _static_obstacle(route, s, name="car"):
    xy, yaw = route.pose(s)
    return AgentSpec(CLASS[name], SIZES[name], "test", xy=xy, yaw=float(yaw))


def test_expert_stops_before_a_static_obstacle():
    road = straight_road()
    route = road.routes["straight"]
    steps, dt = 121, 0.1
    tracks = simulate_agents([_static_obstacle(route, 160.0)], steps, dt)
    ego = simulate_expert(route, tracks, steps, dt, cruise=10.0, v0=10.0, s0=100.0)
    s_final, _ = route.project(ego.xy[-1])
    assert ego.speed[-1] < 0.3  # stopped
    assert s_final + EGO_FRONT < 160.0 - SIZES["car"][1] / 2  # and short of the obstacle
    assert not colliding_agents(ego.xy, ego.yaw, tracks.xy, tracks.yaw, tracks.size).any()
    # 10 Hz integration, sampled at 2 Hz: free driving covers speed * 0.5 s per key frame.
    free = simulate_expert(route, simulate_agents([], steps, dt), steps, dt, cruise=10.0, v0=10.0, s0=100.0)
    step = np.linalg.norm(np.diff(free.xy[::5], axis=0), axis=1)
    assert np.allclose(step, 5.0, atol=0.05)


def test_expert_follows_idm_lead_and_turns():
    road = junction_road(0.0, ("E", "N", "W", "S"))
    route = road.routes["right"]
    steps, dt = 201, 0.1
    ego = simulate_expert(route, simulate_agents([], steps, dt), steps, dt, cruise=10.0, v0=10.0, s0=route.length / 2 - 80)
    # It turned right: ends heading about east (yaw 0), slowed for the bend (<= ~5 m/s there).
    assert abs(np.angle(np.exp(1j * ego.yaw[-1]))) < 0.15
    assert ego.yaw_rate.min() < -0.3 and ego.yaw_rate.max() < 0.05  # clockwise: negative yaw rate
    kappa = np.abs(route.curvature_at(route.project(ego.xy)[0]))
    assert ego.speed[kappa > 0.08].max() < 6.0


def test_collision_check_finds_overlap_and_clearance():
    ego_xy = np.array([[0.0, 0.0], [0.0, 5.0]])
    ego_yaw = np.full(2, np.pi / 2)
    size = np.array([[1.95, 4.6, 1.7], [1.95, 4.6, 1.7]])
    # Agent 0 sits 4 m ahead of the ego centre at step 1 (overlap); agent 1 is 3 m to the side.
    agent_xy = np.array([[[0.0, 40.0], [0.0, 5.0 + 0.5 + 4.0]], [[3.0, 0.5], [3.0, 5.5]]])
    agent_yaw = np.full((2, 2), np.pi / 2)
    hit = colliding_agents(ego_xy, ego_yaw, agent_xy, agent_yaw, size)
    assert hit.tolist() == [True, False]
    # With a 1.2 m margin the side car (gap 3 - 0.925 - 0.975 = 1.1 m) counts too.
    assert colliding_agents(ego_xy, ego_yaw, agent_xy, agent_yaw, size, margin=1.2).tolist() == [True, True]
    corners = box_corners(np.array([0.0, 0.0]), np.array(np.pi / 2), 2.0, 4.0)
    assert np.isclose(shapely.Polygon(corners).area, 8.0)
    assert np.allclose(np.abs(corners).max(axis=0), [1.0, 2.0])  # l along +y


def test_raster_hides_class_but_shows_map():
    cfg = WorldConfig(raster_noise=0.0, raster_dropout=0.0)
    rng = np.random.default_rng(0)
    box = np.array([[2.0, 10.0, 0.5, 1.0, 1.0, 1.0, np.pi / 2]])
    pieces = [(0, "white", np.array([[-5.0, -30.0], [-5.0, 30.0]])), (2, "curb", np.array([[10.0, -30.0], [10.0, 30.0]]))]
    a = render_raster(box, box[:, :2], box[:, 6], np.array([0.5]), pieces, 0.0, cfg, np.random.default_rng(1))
    b = render_raster(box, box[:, :2], box[:, 6], np.array([0.5]), pieces, 0.0, cfg, np.random.default_rng(1))
    assert a.shape == (3, 100, 100) and a.dtype == np.float32
    assert np.array_equal(a, b)  # the raster is a function of geometry, never of the label
    col_paint = int((-5.0 + 15) / 30 * 100)
    assert (a[2, :, col_paint] > 0.5).all()  # lane paint in intensity along the whole line
    col_curb = int((10.0 + 15) / 30 * 100)
    assert np.allclose(a[1, :, col_curb], 0.15, atol=1 / 64)  # curbs as low height
    row, col = int((10.0 + 30) / 60 * 100), int((2.0 + 15) / 30 * 100)
    assert a[0, row, col] == 1.0 and np.isclose(a[1, row, col], 1.0, atol=1 / 64)
    # The motion cue: where the object was 0.5 s ago reads 0.5.
    moved = render_raster(box, box[:, :2] - [0.0, 3.0], box[:, 6], np.array([0.5]), [], 0.0, cfg, rng)
    assert moved[0, int((7.0 + 30) / 60 * 100), col] == 0.5


def _densify_by_segment(points, spacing):
    """The per-segment loop _densify replaced (the reference its bytes must match)."""
    seg = np.diff(points, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / spacing).astype(int))
    out = [points[:1]]
    for p, d, m in zip(points[:-1], seg, n):
        out.append(p + d * (np.arange(1, m + 1) / m)[:, None])
    return np.concatenate(out)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_densify_matches_the_segment_loop_byte_for_byte(dtype):
    rng = np.random.default_rng(3)
    for count in (1, 2, 3, 17):
        points = rng.uniform(-30, 30, (count, 2)).astype(dtype)
        if count > 2:
            points[2] = points[1]  # a zero-length segment: one step, on the point itself
        for spacing in (0.15, 1.0, 100.0):
            dense, reference = _densify(points, spacing), _densify_by_segment(points, spacing)
            assert dense.dtype == reference.dtype and dense.shape == reference.shape
            assert dense.tobytes() == reference.tobytes()
    # by hand: a 1 m segment at 0.3 m spacing is cut into ceil(1 / 0.3) = 4 steps of 0.25 m
    assert np.array_equal(_densify(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.3)[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])


def test_camera_rig_conventions():
    K, cam2ego, ground, depth = camera_rig(64, 176)
    assert K.shape == (6, 3, 3) and cam2ego.shape == (6, 4, 4)
    # CAM_FRONT looks along ego +y with x right and y down.
    R = cam2ego[0, :3, :3]
    assert np.allclose(R[:, 2], [0, 1, 0]) and np.allclose(R[:, 0], [1, 0, 0]) and np.allclose(R[:, 1], [0, 0, -1])
    # A point 20 m straight ahead at camera height projects to the image centre.
    p = np.array([0.0, 20.0 + cam2ego[0, 1, 3], cam2ego[0, 2, 3]])
    pc = R.T @ (p - cam2ego[0, :3, 3])
    uv = K[0] @ pc / pc[2]
    assert np.allclose(uv[:2], [88.0, 32.0])
    # CAM_BACK looks backwards, the lower image half sees the ground.
    assert np.allclose(cam2ego[3, :3, 2], [0, -1, 0], atol=1e-9)
    assert np.isfinite(depth[0, 40:]).all() and not np.isfinite(depth[0, :30]).any()
    assert (ground[0, 40:, :, 1] > 0).all()


def test_presets_and_bad_config():
    assert world_preset("smoke").num_train < 100
    assert world_preset("nano").num_train == 8000
    assert world_preset("smoke").sensors == ("raster", "camera") and world_preset("nano").sensors == ("raster",)
    with pytest.raises(ConfigError, match="valid presets: smoke, nano, full"):
        world_preset("huge")
    with pytest.raises(ConfigError, match="unknown config key 'straight_bais'"):
        apply_overrides(WorldConfig(), ["straight_bais=0.5"])
    for knob in KNOBS:
        with pytest.raises(ConfigError, match=knob):
            apply_overrides(WorldConfig(), [f"{knob}=1.5"]).validate()
    with pytest.raises(ConfigError, match="sensors"):
        apply_overrides(WorldConfig(), ["sensors=[lidar]"]).validate()
    cfg = apply_overrides(world_preset("nano"), ["sensors=[raster,camera]", "straight_bias=0.3"]).validate()
    assert cfg.sensors == ("raster", "camera") and cfg.straight_bias == 0.3


def _latents(cfg, split, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    return [draw_latents(rng, cfg, split, 10) for _ in range(n)]


def test_latent_draws_follow_the_knobs():
    """Each knob's mechanism on the scene latents (fast; the slow tests check the frames)."""
    on, off = WorldConfig(), WorldConfig(**{k: 0.0 for k in KNOBS})
    L1, L0 = _latents(on, "train"), _latents(off, "train")

    def rate(L, key, given=None):
        sel = [l for l in L if given is None or given(l)]
        return np.mean([getattr(l, key) for l in sel])

    crosswalk = lambda l: l.road_type in ("intersection", "t_junction") or l.midblock_crosswalk  # noqa: E731
    # co-occurrence
    assert rate(L1, "pedestrians", crosswalk) > 0.7 and rate(L1, "pedestrians", lambda l: not crosswalk(l)) < 0.1
    assert abs(rate(L0, "pedestrians", crosswalk) - rate(L0, "pedestrians", lambda l: not crosswalk(l))) < 0.06
    assert rate(L1, "cones", lambda l: l.barriers) == 1.0 and rate(L1, "cones", lambda l: not l.barriers) == 0.0
    assert abs(rate(L0, "cones", lambda l: l.barriers) - rate(L0, "cones", lambda l: not l.barriers)) < 0.05
    # straight bias: share of straight-route scenes
    assert 0.6 < np.mean([l.maneuver == "straight" for l in L1]) < 0.7
    assert np.mean([l.maneuver == "straight" for l in L0]) < 0.15
    # intersection -> decelerate: braking events concentrated at junctions
    junction = lambda l: l.road_type in ("intersection", "t_junction")  # noqa: E731
    event = lambda l: l.lead_braking or l.crossing_traffic  # noqa: E731
    p1 = [np.mean([event(l) for l in L1 if junction(l) == j]) for j in (True, False)]
    p0 = [np.mean([event(l) for l in L0 if junction(l) == j]) for j in (True, False)]
    # at strength 1: 0.85 * 0.6 (ego inertia's calm factor) at junctions, 0.0525 * 0.6 elsewhere
    assert 0.46 < p1[0] < 0.56 and p1[1] < 0.05 and abs(p0[0] - p0[1]) < 0.05
    assert not any(l.event_at_junction for l in L0)
    # map inertia and ego inertia
    assert rate(L1, "cut_in") < 0.05 and rate(L0, "cut_in") > 0.3
    assert rate(L1, "equilibrium_start") == 1.0 and rate(L0, "equilibrium_start") < 0.3
    assert rate(L1, "barriers") < 0.08 and rate(L0, "barriers") > 0.15  # fewer speed-changing zones


def test_counterfactual_latents_break_one_correlation():
    cfg = WorldConfig()
    junction = lambda l: l.road_type in ("intersection", "t_junction")  # noqa: E731
    L = _latents(cfg, "cf_empty_intersection", 500)
    assert all(junction(l) and l.maneuver == "straight" and not (l.lead_braking or l.crossing_traffic or l.pedestrians or l.cut_in) for l in L)
    L = _latents(cfg, "cf_midblock_brake", 500)
    assert all(l.lead_braking and not junction(l) for l in L)
    L = _latents(cfg, "cf_jaywalk", 500)
    assert all(l.jaywalk and not junction(l) and not l.midblock_crosswalk for l in L)
    L = _latents(cfg, "cf_cones_alone", 500)
    assert all(l.cones and not l.barriers and not l.construction_vehicle for l in L)
    L = _latents(cfg, "cf_cut_in", 500)
    assert all(l.cut_in for l in L)
    assert all(l.equilibrium_start for l in L)
