"""Planning L2 / collision against hand-computed cases, both protocols, both collision tests."""

import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval.planning import (
    PlanningMetricConfig,
    planning_metrics,
    planning_per_frame,
    planning_scores_per_frame,
    sparsedrive_heading,
)

T = np.arange(1, 7) * 0.5


def straight(speed, x=0.0):
    return np.stack([np.full(6, x), speed * T], axis=1)


def test_l2_both_protocols_hand_values():
    gt = straight(4.0)  # y = 2, 4, ..., 12
    plan = gt.copy()
    plan[:, 0] += np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])  # lateral error 0.1 k at step k
    samples = [eval_sample("a", ego_future=gt)]
    stp3 = planning_metrics(plan[None], samples, protocol="stp3")
    assert stp3["protocol"] == "stp3" and stp3["num_frames"] == 1
    assert stp3["L2"]["1s"] == pytest.approx(0.15)        # mean(0.1, 0.2)
    assert stp3["L2"]["2s"] == pytest.approx(0.25)        # mean(0.1..0.4)
    assert stp3["L2"]["3s"] == pytest.approx(0.35)        # mean(0.1..0.6)
    assert stp3["L2"]["avg"] == pytest.approx(0.25)
    uniad = planning_metrics(plan[None], samples, protocol="uniad")
    assert uniad["protocol"] == "uniad"
    assert [uniad["L2"][h] for h in ("1s", "2s", "3s")] == pytest.approx([0.2, 0.4, 0.6])
    assert uniad["L2"]["avg"] == pytest.approx(0.4)


def test_frames_without_full_future_are_left_out():
    gt = straight(4.0)
    good = eval_sample("good", ego_future=gt)
    mask = np.ones(6, bool)
    mask[5] = False
    partial = eval_sample("partial", ego_future=gt, ego_future_mask=mask)
    plans = np.stack([gt + [1.0, 0.0], gt + [10.0, 0.0]])  # the partial frame has a huge error
    m = planning_metrics(plans, [good, partial])
    assert m["num_frames"] == 1 and m["num_frames_skipped"] == 1
    assert m["L2"]["avg"] == pytest.approx(1.0)


def test_grid_collision_hand_case_both_protocols():
    # GT drives straight at 4 m/s: y = 2 ... 12. A parked car (4 m long, 2 m wide, along y) sits
    # at x = 3, y = 8. The plan veers right to x = 3 from step 3 on (y as GT).
    car = [3.0, 8.0, 0.0, 2.0, 4.0, 1.5, np.pi / 2]
    sample = eval_sample("c", ego_future=straight(4.0), boxes=[car], labels=[0])
    plan = straight(4.0)
    plan[2:, 0] = 3.0
    per = planning_per_frame(plan[None], [sample])
    # Ego box y-range at step k: [y_k + 0.5 - 2.042, y_k + 0.5 + 2.042]; car y-range [6, 10].
    # step 3 (y=6): [4.458, 8.542] overlaps; step 4 (y=8): overlaps; step 5 (y=10): [8.458, 12.542]
    # overlaps; step 6 (y=12): [10.458, 14.542] does not.
    assert per.collision[0].tolist() == [False, False, True, True, True, False]
    assert not per.gt_collision.any()
    stp3 = planning_metrics(plan[None], [sample], protocol="stp3")
    assert stp3["collision"]["1s"] == pytest.approx(0.0)
    assert stp3["collision"]["2s"] == pytest.approx(50.0)            # 2 of 4 steps
    assert stp3["collision"]["3s"] == pytest.approx(100 * 3 / 6)
    assert stp3["collision"]["avg"] == pytest.approx((0 + 50 + 50) / 3)
    uniad = planning_metrics(plan[None], [sample], protocol="uniad")
    assert [uniad["collision"][h] for h in ("1s", "2s", "3s")] == pytest.approx([0.0, 100.0, 0.0])


def test_grid_collision_respects_the_grid_cells_not_the_exact_boxes():
    # The exact boxes overlap by 0.125 m (ego x up to 0.925, car from x = 0.8), but on the 0.5 m
    # grid the ego covers cell centres x = -0.75 ... 0.75 and the car 1.25 ...: no shared cell,
    # no collision. With the car starting at x = 0.7 both cover the cells at x = 0.75.
    gt = straight(4.0, x=-10.0)  # GT far away: no GT collision
    plan = np.stack([np.zeros(6), np.full(6, 5.0)], axis=1)  # ego stands still at y = 5
    far = eval_sample("far", ego_future=gt, boxes=[[0.8 + 1.0, 5.5, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    near = eval_sample("near", ego_future=gt, boxes=[[0.7 + 1.0, 5.5, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    per = planning_per_frame(np.stack([plan, plan]), [far, near])
    assert not per.collision[0].any()
    assert per.collision[1].all()


def test_steps_where_the_gt_collides_are_set_to_zero():
    # A car sits right on the GT path at steps 1-2 only (mask), and the plan follows the GT.
    car = [0.0, 3.0, 0.0, 2.0, 4.0, 1.5, np.pi / 2]
    mask = np.array([[True, True, False, False, False, False]])
    sample = eval_sample("g", ego_future=straight(4.0), boxes=[car], labels=[0], agent_future_mask=mask)
    plan = straight(4.0)
    per = planning_per_frame(plan[None], [sample])
    assert per.gt_collision[0].tolist() == [True, True, False, False, False, False]
    assert not per.collision.any()
    m = planning_metrics(plan[None], [sample])
    assert m["collision"]["1s"] == 0.0 and m["gt_collision_steps"] == 2


def test_barriers_and_cones_never_collide_and_masked_steps_do_not_count():
    cone = [0.0, 8.0, 0.0, 0.5, 0.5, 1.0, 0.0]
    barrier = [0.0, 8.0, 0.0, 2.5, 0.5, 1.0, 0.0]
    car = [0.0, 8.0, 0.0, 2.0, 4.0, 1.5, np.pi / 2]
    gt = straight(4.0, x=-10.0)
    plan = np.stack([np.zeros(6), np.full(6, 8.0)], axis=1)
    statics = eval_sample("s", ego_future=gt, boxes=[cone, barrier], labels=[9, 5])
    masked = eval_sample("m", ego_future=gt, boxes=[car], labels=[8], agent_future_mask=np.zeros((1, 6), bool))
    pedestrian = eval_sample("p", ego_future=gt, boxes=[car], labels=[8])
    per = planning_per_frame(np.stack([plan] * 3), [statics, masked, pedestrian])
    assert not per.collision[0].any() and not per.collision[1].any()
    assert per.collision[2].all()


def test_agent_future_positions_and_headings_are_used_per_step():
    # A car crossing from the right: at step k its centre is at x = 12 - 2.5k, y = 10, heading along -x.
    k = np.arange(1, 7)
    future = np.stack([12.0 - 2.5 * k, np.full(6, 10.0)], axis=1)
    car = [12.0, 10.0, 0.0, 2.0, 4.0, 1.5, np.pi]
    sample = eval_sample("x", ego_future=straight(4.0, x=-20.0), boxes=[car], labels=[0],
                         agent_future=future[None], agent_future_yaw=np.full((1, 6), np.pi))
    plan = np.stack([np.zeros(6), np.full(6, 9.5)], axis=1)  # ego waits at y = 9.5 (box y 7.96 .. 12.04)
    per = planning_per_frame(plan[None], [sample])
    # car x-range at step k: [10 - 2.5k, 14 - 2.5k]; ego cell centres x = -0.75, -0.25, 0.25, 0.75.
    # k=3: [2.5, 6.5] none; k=4: [0, 4] holds 0.25, 0.75; k=5: [-2.5, 1.5] all; k=6: [-5, -1] none.
    assert per.collision[0].tolist() == [False, False, False, True, True, False]


def test_polygon_collision_rotates_the_ego_box_along_the_path():
    # Ego drives diagonally (45 deg) at 2 m per step in x and y. A thin car stands at the point the
    # axis-aligned box would clip but the rotated box clears.
    k = np.arange(1, 7)
    path = np.stack([2.0 * k, 2.0 * k], axis=1)
    yaw = sparsedrive_heading(path)
    assert yaw == pytest.approx(np.full(6, np.pi / 4))
    # At step 3 the rotated box centre is (6, 6) + 0.5 (cos45, sin45); its corners reach 0.925 m
    # across the path. A car centred 1.8 m across the path (towards -x, +y) with width 0.6 along
    # the path direction: gap = 1.8 - 0.925 - 0.3 = 0.575 m > 0 -> polygon: no collision.
    across = np.array([-np.sqrt(0.5), np.sqrt(0.5)])
    centre = path[2] + 0.5 * np.array([np.sqrt(0.5), np.sqrt(0.5)]) + 1.8 * across
    car = [centre[0], centre[1], 0.0, 0.6, 0.6, 1.5, np.pi / 4]
    mask = np.zeros((1, 6), bool)
    mask[0, 2] = True
    sample = eval_sample("d", ego_future=straight(4.0, x=-20.0), boxes=[car], labels=[0], agent_future_mask=mask)
    poly = planning_per_frame(path[None], [sample], collision="polygon")
    assert not poly.collision.any()
    # Move it to 1.1 m across: gap = 1.1 - 0.925 - 0.3 < 0 -> collision at step 3 only.
    centre2 = path[2] + 0.5 * np.array([np.sqrt(0.5), np.sqrt(0.5)]) + 1.1 * across
    car2 = [centre2[0], centre2[1], 0.0, 0.6, 0.6, 1.5, np.pi / 4]
    sample2 = eval_sample("d2", ego_future=straight(4.0, x=-20.0), boxes=[car2], labels=[0], agent_future_mask=mask)
    poly2 = planning_per_frame(path[None], [sample2], collision="polygon")
    assert poly2.collision[0].tolist() == [False, False, True, False, False, False]
    # The axis-aligned grid test sees the 1.8 m car: the unrotated 1.85 x 4.084 box sticks out
    # along +y into it.
    grid = planning_per_frame(path[None], [sample], collision="grid")
    assert grid.collision[0, 2]
    m = planning_metrics(path[None], [sample2], collision="polygon")
    assert m["collision_method"] == "polygon"
    assert m["collision"]["2s"] == pytest.approx(25.0)


def test_still_path_heads_straight_ahead():
    assert sparsedrive_heading(np.zeros((6, 2)) + [0.1, 0.1]) == pytest.approx(np.full(6, np.pi / 2))


def test_per_frame_scores_average_to_the_summary():
    gt = straight(4.0)
    samples = [eval_sample(f"f{i}", ego_future=gt) for i in range(3)]
    plans = np.stack([gt + [0.5 * i, 0.0] for i in range(3)])
    per = planning_per_frame(plans, samples)
    scores = planning_scores_per_frame(per, "stp3")
    assert scores["L2.avg"] == pytest.approx([0.0, 0.5, 1.0])
    assert planning_metrics(plans, samples)["L2"]["avg"] == pytest.approx(0.5)


def test_clear_errors():
    s = eval_sample()
    with pytest.raises(ValueError, match="shape"):
        planning_metrics(np.zeros((1, 5, 2)), [s])
    with pytest.raises(ValueError, match="one plan per sample"):
        planning_metrics(np.zeros((2, 6, 2)), [s])
    with pytest.raises(ValueError, match="protocol"):
        planning_metrics(np.zeros((1, 6, 2)), [s], protocol="vad")
    with pytest.raises(ValueError, match="collision"):
        PlanningMetricConfig(collision="raster").check()


def test_ego_box_centre_is_half_a_metre_ahead():
    # Ego stands at the origin: its box spans y in [-1.542, 2.542] (cell centres -1.25 ... 2.25).
    # A car whose box starts at y = 2.2 (cells from 2.25) touches it; a car ending at y = -1.7
    # (cells up to -1.75) behind it does not. Without the 0.5 m offset it would be the reverse.
    gt = straight(4.0, x=-20.0)
    plan = np.zeros((1, 6, 2))
    ahead = eval_sample("ahead", ego_future=gt, boxes=[[0, 4.2, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    behind = eval_sample("behind", ego_future=gt, boxes=[[0, -3.7, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    per = planning_per_frame(np.concatenate([plan, plan]), [ahead, behind])
    assert per.collision[0].all() and not per.collision[1].any()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_plans_are_refused(bad):
    plans = np.stack([straight(4.0), straight(4.0)])
    plans[1, 3, 0] = bad
    with pytest.raises(ValueError, match="plans hold NaN or inf"):
        planning_metrics(plans, [eval_sample("a"), eval_sample("b")])


def test_no_valid_frame_gives_nan_means_and_counts_the_skipped():
    mask = np.array([True, True, True, True, True, False])
    samples = [eval_sample(f"p{i}", ego_future=straight(4.0), ego_future_mask=mask) for i in range(2)]
    m = planning_metrics(np.stack([straight(4.0)] * 2), samples)
    assert m["num_frames"] == 0 and m["num_frames_skipped"] == 2 and m["gt_collision_steps"] == 0
    for metric in ("L2", "collision"):
        for h in ("1s", "2s", "3s", "avg"):
            assert np.isnan(m[metric][h]), (metric, h)


def test_cells_beyond_the_grid_never_collide_but_polygons_do():
    # Ego stands at y = 60 for 6 steps, a car sits on it: every cell lies beyond +-50 m, so the
    # grid test finds nothing; the polygon test has no grid and finds all 6 steps.
    gt = straight(4.0, x=-20.0)
    plan = np.repeat([[0.0, 60.0]], 6, axis=0)
    car = eval_sample("far", ego_future=gt, boxes=[[0.0, 60.5, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    assert not planning_per_frame(plan[None], [car], collision="grid").collision.any()
    assert planning_per_frame(plan[None], [car], collision="polygon").collision.all()


def test_the_grid_edge_cell_still_counts():
    # Ego at y = 48.5: its box spans y in [46.958, 51.042], cell centres 47.25 ... 49.75 (the
    # last row of the grid: -50 + 199.5 * 0.5). A car over y in [49.6, 53.6] covers the centre
    # 49.75: a collision. A car over [50.0, 54.0] covers only centres 50.25 ... beyond the grid: none.
    gt = straight(4.0, x=-20.0)
    plan = np.repeat([[0.0, 48.5]], 6, axis=0)
    edge = eval_sample("edge", ego_future=gt, boxes=[[0.0, 51.6, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    beyond = eval_sample("beyond", ego_future=gt, boxes=[[0.0, 52.0, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])
    per = planning_per_frame(np.stack([plan, plan]), [edge, beyond], collision="grid")
    assert per.collision[0].all() and not per.collision[1].any()


def test_touching_counts_as_collision():
    # An ego box 4 m x 2 m (exact in binary) standing at the origin, centre 0.5 m ahead: y in
    # [-1.5, 2.5]. Polygon: a car over y in [2.5, 6.5] touches its front edge -> collision; one
    # over [2.51, 6.51] does not. Grid: the ego covers cell centres up to y = 2.25; a car over
    # [2.25, 6.25] has that centre on its boundary (included) -> collision; [2.26, 6.26] does not.
    gt = straight(4.0, x=-20.0)
    plan = np.zeros((1, 6, 2))
    cfg = dict(ego_length=4.0, ego_width=2.0, ego_center_offset=0.5)

    def car_from(y0):
        return eval_sample(f"y{y0}", ego_future=gt, boxes=[[0.0, y0 + 2.0, 0, 2.0, 4.0, 1.5, np.pi / 2]], labels=[0])

    poly = PlanningMetricConfig(collision="polygon", **cfg)
    per = planning_per_frame(np.concatenate([plan, plan]), [car_from(2.5), car_from(2.51)], config=poly)
    assert per.collision[0].all() and not per.collision[1].any()
    grid = PlanningMetricConfig(collision="grid", **cfg)
    per = planning_per_frame(np.concatenate([plan, plan]), [car_from(2.25), car_from(2.26)], config=grid)
    assert per.collision[0].all() and not per.collision[1].any()
