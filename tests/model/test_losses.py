"""Each VAD loss term against values computed by hand."""

import dataclasses
import math
from types import SimpleNamespace

import pytest
import torch

from causalvad.data.batch import Targets
from causalvad.geometry import normalize_xy
from causalvad.model.box_code import encode_boxes
from causalvad.model.config import LossConfig
from causalvad.geometry import DETECTION_CLASSES
from causalvad.model.losses import (
    boundary_crossed,
    class_indices,
    constraint_inputs,
    detection_layer_loss,
    direction_loss_sum,
    ego_agent_collision_loss,
    ego_boundary_loss,
    ego_lane_direction_loss,
    map_layer_loss,
    map_targets,
    motion_loss,
    planning_imitation,
    planning_imitation_all_heads,
    segments_intersect,
    sigmoid_focal_sum,
    wrap_half_pi,
)

A, G = 0.25, 2.0


def focal_by_hand(logit, target):
    p = 1 / (1 + math.exp(-logit))
    if target == 1:
        return -A * (1 - p) ** G * math.log(p)
    return -(1 - A) * p ** G * math.log(1 - p)


def make_targets(boxes, labels, velocities=None, agent_future=None, agent_mask=None, polylines=None, map_labels=None):
    n = boxes.shape[0]
    m = 0 if polylines is None else polylines.shape[0]
    return Targets(
        boxes=boxes[None], velocities=(velocities if velocities is not None else torch.zeros(n, 2))[None],
        labels=labels[None], box_mask=torch.ones(1, n, dtype=torch.bool),
        agent_future=(agent_future if agent_future is not None else torch.zeros(n, 6, 2))[None],
        agent_future_yaw=torch.zeros(1, n, 6),
        agent_future_mask=(agent_mask if agent_mask is not None else torch.zeros(n, 6, dtype=torch.bool))[None],
        map_polylines=(polylines if polylines is not None else torch.zeros(1, 20, 2))[None],
        map_labels=(map_labels if map_labels is not None else torch.full((1,), -1))[None],
        map_mask=torch.ones(1, max(m, 1), dtype=torch.bool) if m else torch.zeros(1, 1, dtype=torch.bool),
        ego_future=torch.zeros(1, 6, 2), ego_future_mask=torch.ones(1, 6, dtype=torch.bool),
    )


def test_sigmoid_focal_sum_hand_value():
    logits = torch.tensor([[0.0, 2.0], [-1.0, 0.5]])
    targets = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    expected = focal_by_hand(0.0, 1) + focal_by_hand(2.0, 0) + focal_by_hand(-1.0, 0) + focal_by_hand(0.5, 1)
    assert math.isclose(sigmoid_focal_sum(logits, targets, A, G).item(), expected, rel_tol=1e-5)


def test_detection_layer_loss_hand_value():
    cfg = LossConfig()
    boxes = torch.tensor([[1.0, 10.0, 0.0, 2.0, 4.0, 1.5, 0.3], [-5.0, -8.0, 0.5, 1.0, 1.0, 1.0, -1.0]])
    vel = torch.tensor([[1.0, 2.0], [0.0, -1.0]])
    labels = torch.tensor([0, 8])
    targets = make_targets(boxes, labels, vel)
    gt_code = encode_boxes(boxes, vel)
    pred = torch.zeros(1, 3, 10)
    pred[0, 2] = gt_code[0] + 0.1  # query 2 <- gt 0, every dim off by 0.1
    pred[0, 0] = gt_code[1]
    pred[0, 0, 9] += 1.0           # query 0 <- gt 1, only vy off by 1 (code weight 0.2)
    pred[0, 1] = 50.0              # query 1 far away
    logits = torch.full((1, 3, 10), -2.0)
    logits[0, 2, 0] = 1.0
    logits[0, 0, 8] = 1.5
    cls, box, matches = detection_layer_loss(logits, pred, targets, cfg)
    assert matches[0][0].tolist() == [0, 2] and matches[0][1].tolist() == [1, 0]
    expected_box = (8 * 0.1 + 2 * 0.2 * 0.1 + 0.2 * 1.0) / 2
    assert math.isclose(box.item(), expected_box, rel_tol=1e-5)
    total = 0.0
    for q in range(3):
        for c in range(10):
            positive = (q, c) in ((2, 0), (0, 8))
            total += focal_by_hand(logits[0, q, c].item(), int(positive))
    assert math.isclose(cls.item(), total / 2, rel_tol=1e-5)


def test_map_layer_loss_points_and_direction():
    cfg = LossConfig()
    line = torch.stack([torch.full((20,), 2.0), torch.linspace(-20, 20, 20)], -1)  # metres, along +y
    targets = make_targets(torch.zeros(0, 7), torch.zeros(0, dtype=torch.long), polylines=line[None], map_labels=torch.tensor([2]))
    gts = map_targets(targets)
    pred = normalize_xy(line.flip(0))[None, None] + 0.01  # reversed and off by 0.01 everywhere
    logits = torch.tensor([[[-3.0, -3.0, 2.0]]])
    cls, pts, dirn = map_layer_loss(logits, pred, gts, cfg)
    assert math.isclose(pts.item(), 40 * 0.01, rel_tol=1e-4)
    expected_cls = focal_by_hand(-3.0, 0) * 2 + focal_by_hand(2.0, 1)
    assert math.isclose(cls.item(), expected_cls, rel_tol=1e-5)
    assert dirn.item() < 1e-5  # same direction once the best order is taken


def test_map_targets_orders_of_a_polygon():
    angles = torch.linspace(0, 2 * math.pi, 20)
    ring = torch.stack([5 * angles.cos(), 5 * angles.sin()], -1)
    ring[-1] = ring[0]
    targets = make_targets(torch.zeros(0, 7), torch.zeros(0, dtype=torch.long), polylines=ring[None], map_labels=torch.tensor([1]))
    (_, orders, valid), = map_targets(targets)
    assert orders.shape == (1, 19, 20, 2) and valid.all()  # VAD's v2
    (_, orders, _), = map_targets(targets, both_directions=True)
    assert orders.shape == (1, 38, 20, 2)


def test_direction_loss_perpendicular_is_one_per_segment():
    gt = torch.stack([torch.zeros(20), torch.arange(20.0)], -1)[None]
    pred = torch.stack([torch.arange(20.0), torch.zeros(20)], -1)[None]
    assert math.isclose(direction_loss_sum(pred, gt).item(), 19.0, rel_tol=1e-6)
    assert math.isclose(direction_loss_sum(gt.flip(1), gt).item(), 38.0, rel_tol=1e-6)


def test_motion_loss_best_mode_at_last_valid_step():
    boxes = torch.tensor([[3.0, 4.0, 0, 2, 4, 1.5, 0]])
    t = torch.arange(1, 7.0)
    future = torch.stack([torch.full((6,), 3.0), 4.0 + t], -1)  # moves +1 m/step in y
    mask = torch.tensor([[True, True, True, True, False, False]])
    targets = make_targets(boxes, torch.tensor([0]), agent_future=future[None], agent_mask=mask)
    rel = torch.zeros(1, 2, 2, 6, 2)  # B=1, Q=2, K=2 modes
    rel[0, 1, 0, :, 1] = 2.0 * t      # mode 0: too fast: endpoint error at step 4 = 4 m
    rel[0, 1, 1, :, 1] = t + 0.5      # mode 1: 0.5 m off everywhere (offsets: only the first) -> best
    scores = torch.tensor([[[0.0, 0.0], [1.0, -1.0]]])
    matches = [(torch.tensor([1]), torch.tensor([0]))]
    reg, cls = motion_loss(rel, scores, matches, targets, LossConfig(motion_best_mode_at="last_valid"))
    assert math.isclose(reg.item(), 0.5, rel_tol=1e-5)  # L1 on per-step offsets
    # every query enters the mode focal loss; the unmatched query 0 has an all-zero target
    expected_cls = 2 * focal_by_hand(0.0, 0) + focal_by_hand(1.0, 0) + focal_by_hand(-1.0, 1)
    assert math.isclose(cls.item(), expected_cls, rel_tol=1e-5)
    reg_pos, _ = motion_loss(rel, scores, matches, targets, LossConfig(trajectory_target="positions", motion_best_mode_at="last_valid"))
    assert math.isclose(reg_pos.item(), 4 * 0.5, rel_tol=1e-5)  # 4 valid steps x 0.5 m
    # VAD ("final", the default): the final step is invalid, its masked distance is 0 for every
    # mode, so mode 0 (too fast: offsets 2 vs 1 m on the 4 valid steps) is the best mode
    reg_final, cls_final = motion_loss(rel, scores, matches, targets, LossConfig())
    assert math.isclose(reg_final.item(), 4 * 1.0, rel_tol=1e-5)
    expected = 2 * focal_by_hand(0.0, 0) + focal_by_hand(1.0, 1) + focal_by_hand(-1.0, 0)
    assert math.isclose(cls_final.item(), expected, rel_tol=1e-5)


def test_motion_loss_best_mode_at_the_final_step():
    boxes = torch.tensor([[0.0, 0.0, 0, 2, 4, 1.5, 0], [5.0, 5.0, 0, 2, 4, 1.5, 0]])
    t = torch.arange(1, 7.0)
    future = torch.stack([torch.zeros(6), t], -1)
    agent_mask = torch.tensor([[True] * 6, [False] * 6])  # agent 1 has no valid future at all
    targets = make_targets(boxes, torch.tensor([0, 0]), agent_future=torch.stack([future, future + 5.0]), agent_mask=agent_mask)
    rel = torch.zeros(1, 2, 2, 6, 2)
    rel[0, 0, 0] = future
    rel[0, 0, 0, 5, 0] = 3.0                # mode 0: exact but 3 m off at the final step
    rel[0, 0, 1] = future + torch.tensor([0.0, 1.0])  # mode 1: 1 m off everywhere -> best at the final step
    scores = torch.tensor([[[0.5, -0.5], [0.2, 0.3]]])
    matches = [(torch.tensor([0, 1]), torch.tensor([0, 1]))]
    reg, cls = motion_loss(rel, scores, matches, targets, LossConfig())
    assert math.isclose(reg.item(), 1.0 / 2, rel_tol=1e-5)  # mode 1's offsets: 1 m at step 1 only; 2 matched
    # VAD: agent 1 (no valid step) still gets a mode target, mode 0
    expected = focal_by_hand(0.5, 0) + focal_by_hand(-0.5, 1) + focal_by_hand(0.2, 1) + focal_by_hand(0.3, 0)
    assert math.isclose(cls.item(), expected / 2, rel_tol=1e-5)
    _, cls_old = motion_loss(rel, scores, matches, targets, LossConfig(motion_best_mode_at="last_valid"))
    expected_old = focal_by_hand(0.5, 0) + focal_by_hand(-0.5, 1) + focal_by_hand(0.2, 0) + focal_by_hand(0.3, 0)
    assert math.isclose(cls_old.item(), expected_old / 2, rel_tol=1e-5)


def test_planning_imitation_masked_mean():
    plan = torch.zeros(1, 6, 2)
    gt = torch.ones(1, 6, 2)
    gt[0, 5] = 100.0
    mask = torch.tensor([[True] * 5 + [False]])
    assert math.isclose(planning_imitation(plan, gt, mask, "positions").item(), 1.0, rel_tol=1e-6)
    # offsets: only the first step moves (by 1, 1); the jump to step 6 is masked
    assert math.isclose(planning_imitation(plan, gt, mask, "offsets").item(), 2.0 / 10, rel_tol=1e-6)


@pytest.mark.parametrize("target", ["offsets", "positions"])
def test_planning_imitation_all_heads_divides_by_every_entry(target):
    # B=1, one valid step, error 1.0 (x) on the commanded head; the other heads are far off
    plan_all = torch.full((1, 3, 6, 2), 5.0)
    plan_all[0, 1] = 0.0
    plan_all[0, 1, 0, 0] = 1.0
    gt = torch.zeros(1, 6, 2)
    mask = torch.tensor([[True] + [False] * 5])
    loss = planning_imitation_all_heads(plan_all, gt, mask, torch.tensor([1]), target)
    assert math.isclose(loss.item(), 1.0 / (1 * 3 * 6 * 2), rel_tol=1e-6)  # VAD's mmdet mean
    assert math.isclose(planning_imitation(plan_all[:, 1], gt, mask, target).item(), 0.5, rel_tol=1e-6)


def test_ego_boundary_loss_hand_value():
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 1] = torch.arange(1, 7.0) * 10  # y = 10 ... 60 m
    pts = torch.full((1, 2, 20, 2), 500.0)
    pts[0, 0, 3] = torch.tensor([0.4, 10.0])   # 0.4 m from step 1 (score 0.9): 1 - 0.4 = 0.6
    pts[0, 1, 5] = torch.tensor([0.0, 20.0])   # on step 2 but score 0.2: ignored
    score = torch.tensor([[0.9, 0.2]])
    loss = ego_boundary_loss(plan, pts, score, torch.ones(1, 6, dtype=torch.bool), 0.5, 1.0)
    assert math.isclose(loss.item(), 0.6 / 6, rel_tol=1e-5)


def test_segments_intersect():
    p0, p1 = torch.tensor([0.0, 0.0]), torch.tensor([0.0, 2.0])
    assert segments_intersect(p0, p1, torch.tensor([-1.0, 1.0]), torch.tensor([1.0, 1.0])).item()
    assert not segments_intersect(p0, p1, torch.tensor([-1.0, 3.0]), torch.tensor([1.0, 3.0])).item()  # beyond the end
    assert not segments_intersect(p0, p1, torch.tensor([0.5, 0.0]), torch.tensor([0.5, 2.0])).item()  # parallel
    assert segments_intersect(p0, p1, torch.tensor([0.0, 2.0]), torch.tensor([1.0, 2.0])).item()  # touching counts


def boundary_along_y(y):
    """One boundary (score 0.9) along x = -9.5 ... 9.5 at height y, 1 m apart; a second, low-score one."""
    pts = torch.full((1, 2, 20, 2), 500.0)
    pts[0, 0] = torch.stack([torch.arange(20.0) - 9.5, torch.full((20,), y)], -1)
    pts[0, 1] = torch.stack([torch.full((20,), 0.5), torch.linspace(-30, 30, 20)], -1)  # along the plan, ignored
    return pts, torch.tensor([[0.9, 0.1]])


def test_ego_boundary_loss_is_zero_after_the_plan_crosses_a_boundary():
    plan = torch.tensor([[[0.5, 20.0], [0.5, 24.5], [0.5, 25.25], [0.5, 25.5], [0.5, 25.75], [0.5, 30.0]]])
    pts, score = boundary_along_y(25.0)
    mask = torch.ones(1, 6, dtype=torch.bool)
    # per step 1 - distance: 0, 0.5, 0.75, 0.5, 0.25, 0; the segment step 2 -> 3 crosses y = 25
    assert boundary_crossed(plan, pts, score >= 0.5).tolist() == [[False, False, True, True, True, True]]
    assert math.isclose(ego_boundary_loss(plan, pts, score, mask).item(), 0.5 / 6, rel_tol=1e-5)
    assert math.isclose(ego_boundary_loss(plan, pts, score, mask, crossing_rule=False).item(), 2.0 / 6, rel_tol=1e-5)


def test_ego_boundary_crossing_counts_the_segment_from_the_origin():
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 0] = 0.5
    plan[0, :, 1] = torch.tensor([2.0, 2.25, 2.5, 2.75, 3.0, 3.25])
    pts, score = boundary_along_y(1.5)  # crossed between the origin and step 1
    mask = torch.ones(1, 6, dtype=torch.bool)
    assert boundary_crossed(plan, pts, score >= 0.5).all()
    assert ego_boundary_loss(plan, pts, score, mask).item() == 0.0
    # without the rule: steps 1 and 2 are 0.5 and 0.75 m from the boundary
    assert math.isclose(ego_boundary_loss(plan, pts, score, mask, crossing_rule=False).item(), (0.5 + 0.25) / 6, rel_tol=1e-5)
    assert not boundary_crossed(plan, pts, torch.zeros(1, 2, dtype=torch.bool)).any()  # no boundary kept


def fake_outputs(labels, requires_grad=False):
    """Final-layer outputs for the constraint losses: one confident query per label, agents standing
    at (0, 10) with their mode 1 (the likely one), boundary map element 0 at y = 10.5."""
    q = len(labels)
    det_logits = torch.full((1, 1, q, 10), -5.0)
    for i, c in enumerate(labels):
        det_logits[0, 0, i, c] = 5.0
    det_boxes = torch.zeros(1, 1, q, 10)
    det_boxes[..., 1] = 10.0
    rel = torch.full((1, q, 2, 6, 2), 100.0)
    rel[:, :, 1] = 0.0
    map_points = torch.full((1, 1, 2, 20, 2), 0.99)
    map_points[0, 0, 0] = torch.stack([torch.linspace(0.2, 0.8, 20), torch.full((20,), (10.5 + 30) / 60)], -1)
    map_logits = torch.tensor([[[[-5.0, -5.0, 5.0], [-5.0, -5.0, -5.0]]]])
    if requires_grad:
        for t in (det_boxes, rel, map_points):
            t.requires_grad_(True)
    return SimpleNamespace(det_logits=det_logits, det_boxes=det_boxes, motion_trajs_rel=rel,
                           motion_scores=torch.tensor([[[0.0, 1.0]] * q]), map_points=map_points, map_logits=map_logits)


def test_collision_classes_are_vad_vehicles_only():
    car, bicycle, motorcycle = (DETECTION_CLASSES.index(n) for n in ("car", "bicycle", "motorcycle"))
    c = constraint_inputs(fake_outputs([car, bicycle, motorcycle]), LossConfig())
    assert c["vehicle"].tolist() == [[True, False, False]]
    assert torch.allclose(c["agent_traj"][0, :, 0], torch.tensor([0.0, 10.0]))
    plan = torch.zeros(1, 6, 2)
    plan[0, 0] = torch.tensor([0.0, 10.0])
    mask = torch.ones(1, 6, dtype=torch.bool)
    bike = constraint_inputs(fake_outputs([bicycle]), LossConfig())
    assert ego_agent_collision_loss(plan, bike["agent_traj"], bike["vehicle"], mask).item() == 0.0  # a bicycle is ignored
    old = constraint_inputs(fake_outputs([bicycle]), LossConfig(collision_classes=(0, 1, 2, 3, 4, 6, 7)))
    assert math.isclose(ego_agent_collision_loss(plan, old["agent_traj"], old["vehicle"], mask).item(), (1.5 + 3.0) / 2 / 6, rel_tol=1e-6)


@pytest.mark.parametrize("detach", [False, True])
def test_constraint_losses_backpropagate_into_perception_unless_detached(detach):
    out = fake_outputs([0], requires_grad=True)
    c = constraint_inputs(out, LossConfig(constraint_detach_perception=detach))
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 1] = torch.tensor([9.0, 9.5, 10.0, 10.2, 10.4, 10.45])
    mask = torch.ones(1, 6, dtype=torch.bool)
    loss = ego_boundary_loss(plan, c["map_m"], c["map_prob"][..., 2], mask) + ego_agent_collision_loss(plan, c["agent_traj"], c["vehicle"], mask)
    assert loss.item() > 0
    if detach:
        assert not loss.requires_grad
        return
    loss.backward()
    assert out.map_points.grad.abs().sum() > 0
    assert out.det_boxes.grad[..., :2].abs().sum() > 0 and out.det_boxes.grad[..., 2:].abs().sum() == 0
    assert out.motion_trajs_rel.grad[:, :, 1].abs().sum() > 0 and out.motion_trajs_rel.grad[:, :, 0].abs().sum() == 0


def test_loss_config_rejects_unknown_choices():
    with pytest.raises(ValueError):
        LossConfig(plan_l1_norm="mean")
    with pytest.raises(ValueError):
        dataclasses.replace(LossConfig(), motion_best_mode_at="best")
    with pytest.raises(ValueError):
        LossConfig(collision_classes=("car", "plane"))
    assert class_indices(LossConfig(collision_classes=("0", "truck", 4)).collision_classes) == (0, 1, 4)
    assert class_indices(LossConfig().collision_classes) == (0, 1, 2, 3, 4)  # VAD: index <= 4


def test_ego_agent_collision_loss_hand_value():
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 1] = torch.arange(1, 7.0) * 10
    agents = torch.full((1, 5, 6, 2), 300.0)
    agents[0, 0, 0] = torch.tensor([1.0, 9.0])   # step 1: |dx| 1, |dy| 1 -> (0.5 + 2.0) / 2
    agents[0, 1, 0] = torch.tensor([0.0, 10.5])  # step 1: closer, but not a vehicle
    agents[0, 2, 2] = torch.tensor([2.9, 30.0])  # step 3: |dx| 2.9, |dy| 0 -> (0 + 3.0) / 2
    agents[0, 3, 4] = torch.tensor([2.0, 50.5])  # step 5: |dx| 2.0, |dy| 0.5
    agents[0, 4, 4] = torch.tensor([0.5, 47.5])  # step 5: |dx| 0.5, |dy| 2.5 -> min per axis: (1.0 + 2.5) / 2
    vehicle = torch.tensor([[True, False, True, True, True]])
    loss = ego_agent_collision_loss(plan, agents, vehicle, torch.ones(1, 6, dtype=torch.bool), 3.0, 1.5, 3.0)
    assert math.isclose(loss.item(), (1.25 + 1.5 + 1.75) / 6, rel_tol=1e-5)


def test_ego_lane_direction_loss_hand_value():
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 1] = torch.arange(1, 7.0) * 2.0  # driving along +y (yaw pi/2), 2 m per step
    d = torch.arange(20.0) * 0.5
    lane = torch.stack([d, d], -1) + torch.tensor([0.5, 1.5])  # along (1,1): yaw pi/4, near (0,2)
    pts = torch.full((1, 2, 20, 2), 400.0)
    pts[0, 0] = lane
    pts[0, 1] = lane  # the same line, but its score is low
    score = torch.tensor([[0.8, 0.1]])
    loss = ego_lane_direction_loss(plan, pts, score, torch.ones(1, 6, dtype=torch.bool), 0.5, 2.0)
    # which steps have a lane point within 2 m: compute by hand
    near = [(torch.linalg.norm(lane - plan[0, t], dim=-1).min() < 2.0).item() for t in range(6)]
    assert near[0]
    assert math.isclose(loss.item(), sum(near) * (math.pi / 4) / 6, rel_tol=1e-5)


def test_ego_lane_direction_loss_is_zero_for_a_static_plan():
    plan = torch.zeros(1, 6, 2)
    plan[0, :, 1] = torch.linspace(0.0, 0.9, 6)  # 0.9 m in 3 s: static for VAD
    pts = torch.stack([torch.arange(20.0) * 0.5, torch.arange(20.0) * 0.5], -1)[None, None]
    loss = ego_lane_direction_loss(plan, pts, torch.tensor([[0.9]]), torch.ones(1, 6, dtype=torch.bool))
    assert loss.item() == 0.0


def test_wrap_half_pi_treats_opposite_directions_as_aligned():
    angles = torch.tensor([0.0, math.pi, -math.pi / 3, 3 * math.pi / 4, 2 * math.pi])
    assert torch.allclose(wrap_half_pi(angles), torch.tensor([0.0, 0.0, math.pi / 3, math.pi / 4, 0.0]), atol=1e-6)
