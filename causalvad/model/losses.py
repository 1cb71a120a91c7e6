"""VAD's end-to-end losses (../shared/VAD_SPEC.md "Losses"), each weighted by ``LossConfig``.

``vad_loss(outputs, targets, cfg)`` returns every weighted term by name and their sum "total":
  det_cls, det_box, map_cls, map_pts, map_dir   summed over every decoder layer (VAD's
                                                 auxiliary losses), each layer matched on its own
  motion_reg, motion_cls                         on the agents matched at the last detection layer
  plan_imitation, plan_boundary, plan_collision, plan_lane_dir
Normalisation is documented on ``LossConfig``. The detection, map and motion terms run batched
over layers and samples on the padded GT (masks); only scipy's assignment runs per (layer, sample).

Where VAD's code (hustvl/VAD: ``VAD_head.py`` ``loss_planning`` / ``get_best_fut_preds``,
``utils/plan_loss.py``, ``nuscenes_vad_dataset.py`` ``LiDARInstanceLines``) is followed, with
our former variant kept as a ``LossConfig`` option. VAD's is the default, because ``tiny`` is
meant to reproduce VAD-tiny's training signal; the old variants stay for comparison:
  plan_l1_norm="all_heads"            L1 over all 3 heads, weight = command one-hot x step mask,
                                      mmdet mean over all B*3*T*2 entries ("commanded_valid":
                                      commanded head, divided by its valid entries)
  boundary_crossing_rule=True         the boundary loss is 0 from the first step whose segment
                                      crosses its nearest boundary ("plan_map_bound_loss")
  constraint_detach_perception=False  the constraint losses back-propagate into map points, box
                                      centres and agent trajectories (True: read detached)
  collision_classes                   car, truck, construction_vehicle, bus, trailer (VAD: index
                                      <= 4; our former list also had motorcycle and bicycle)
  motion_best_mode_at="final"         best mode by the masked distance at the final step
                                      ("last_valid": at each agent's last valid step)
  map_polygon_both_directions=False   polygon GT orders: P-1 shifts, one direction (VAD's v2)
Choices beyond VAD, documented here: ``trajectory_target`` (offsets as VAD, or positions); the
constraint losses' means run over valid (sample, step), VAD's over every (sample, step); a
polygon's GT orders shift its 20 resampled points (VAD's v2 shifts the original vertices).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from causalvad.data.batch import Targets
from causalvad.geometry import (
    DETECTION_CLASSES,
    MAP_CLASSES,
    denormalize_xy,
    normalize_xy,
)
from causalvad.model.box_code import encode_boxes
from causalvad.model.config import LossConfig
from causalvad.model.matching import (
    BatchedMatches,
    MapTargets,
    batched_map_targets,
    detection_cost,
    hungarian_batched,
    map_cost,
    padded_orders,
    stack_map_targets,
)

STATIC_PATH_M = 1.0  # VAD: a plan moving less than this from its first to its last step is static
BOUNDARY = MAP_CLASSES.index("boundary")
DIVIDER = MAP_CLASSES.index("divider")


def sigmoid_focal_sum(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Sum over all entries of the sigmoid focal loss (RetinaNet): logits, targets same shape, targets in {0,1}."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return (alpha_t * (1 - p_t).pow(gamma) * ce).sum()


# ---------------------------------------------------------------- detection
class Matched(NamedTuple):
    """Flat matches of one detection layer, all samples: sample (n,), pred (n,) query index and
    gt (n,) padded GT index (into Targets' (B,G) rows), int64 on the outputs' device."""

    sample: torch.Tensor
    pred: torch.Tensor
    gt: torch.Tensor


def _index_tensors(m: BatchedMatches, device) -> tuple[torch.Tensor, ...]:
    """``m``'s flat indices (*leading dims, pred, gt) as int64 tensors on ``device``, in one transfer."""
    return tuple(torch.from_numpy(np.stack([*m.index, m.pred, m.gt])).to(device).unbind(0))


def detection_loss(logits, boxes, targets: Targets, cfg: LossConfig):
    """Every decoder layer at once: logits (L,B,Q,C), boxes (L,B,Q,10) -> (cls, box, pairs, last),
    cls and box unweighted and summed over the layers, each layer matched on its own and divided
    by its number of matches; ``pairs`` the last layer's (pred_idx, gt_idx) per sample, gt_idx into
    the sample's valid GT in order; ``last`` the same as a flat ``Matched``."""
    l, b = logits.shape[:2]
    gt_code = encode_boxes(targets.boxes, targets.velocities)  # (B,G,10); padding rows never match
    cost = detection_cost(logits, boxes, targets.labels, gt_code, cfg.det_match_cls, cfg.det_match_box, cfg.focal_alpha, cfg.focal_gamma)
    m = hungarian_batched(cost, targets.box_mask)
    li, bi, rows, gi = _index_tensors(m, logits.device)
    cls_target = torch.zeros_like(logits)
    cls_target[li, bi, rows, targets.labels[bi, gi]] = 1.0
    code_w = logits.new_tensor(cfg.det_code_weights)
    box_sum = ((boxes[li, bi, rows] - gt_code[bi, gi]).abs() * code_w).sum()
    norm = _per_layer_norm(len(m.pred), l)
    cls = sigmoid_focal_sum(logits, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm
    last_pairs = m.pairs[len(m.pairs) - b:]  # flat order is (layer, sample): the last layer comes last
    first = len(m.pred) - sum(len(r) for r, _ in last_pairs)
    dev = logits.device
    pairs = [(torch.from_numpy(r).to(dev), torch.from_numpy(c).to(dev)) for r, c in last_pairs]
    return cls, box_sum / norm, pairs, Matched(bi[first:], rows[first:], gi[first:])


def _per_layer_norm(num_pairs: int, layers: int) -> int:
    # scipy matches min(queries, GT) pairs in every sample, so every layer has the same count
    return max(num_pairs // max(layers, 1), 1)


def detection_layer_loss(logits, boxes, targets: Targets, cfg: LossConfig):
    """One decoder layer: logits (B,Q,C), boxes (B,Q,10) -> (cls, box, matches) unweighted;
    matches is a list of (pred_idx, gt_idx) per sample, gt_idx into the sample's valid GT."""
    return detection_loss(logits[None], boxes[None], targets, cfg)[:3]


# ---------------------------------------------------------------- map
def map_targets(targets: Targets, both_directions: bool = False):
    """Per sample: (labels (G,), orders (G,O,P,2) normalised, valid (G,O)); see ``padded_orders``."""
    out = []
    for i in range(targets.map_labels.shape[0]):
        m = targets.map_mask[i]
        orders, valid = padded_orders(targets.map_polylines[i][m], both_directions=both_directions)
        out.append((targets.map_labels[i][m], normalize_xy(orders), valid))
    return out


def direction_loss_sum(pred_m: torch.Tensor, gt_m: torch.Tensor) -> torch.Tensor:
    """pred, gt (N,P,2) metres: sum over the N*(P-1) segments of 1 - cos(pred segment, gt segment)."""
    if pred_m.shape[0] == 0:
        return pred_m.new_zeros(())
    dp = pred_m[:, 1:] - pred_m[:, :-1]
    dg = gt_m[:, 1:] - gt_m[:, :-1]
    return (1.0 - F.cosine_similarity(dp, dg, dim=-1, eps=1e-8)).sum()


def map_loss(logits, points, gt: MapTargets, cfg: LossConfig):
    """Every decoder layer at once: logits (L,B,M,3), points (L,B,M,P,2) normalised -> (cls, pts,
    dir) unweighted, summed over the layers, each matched on its own and divided by its matches."""
    cost, best = map_cost(logits, points, gt.labels, gt.orders, gt.valid, cfg.map_match_cls, cfg.map_match_pts, cfg.focal_alpha, cfg.focal_gamma)
    m = hungarian_batched(cost, gt.mask)
    li, bi, rows, gi = _index_tensors(m, logits.device)
    cls_target = torch.zeros_like(logits)
    cls_target[li, bi, rows, gt.labels[bi, gi]] = 1.0
    gt_pts = gt.orders[bi, gi, best[li, bi, rows, gi]]  # (n,P,2), each pair's best order
    pred = points[li, bi, rows]
    pts_sum = (pred - gt_pts).abs().sum()
    dir_sum = direction_loss_sum(denormalize_xy(pred), denormalize_xy(gt_pts))
    norm = _per_layer_norm(len(m.pred), logits.shape[0])
    return sigmoid_focal_sum(logits, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm, pts_sum / norm, dir_sum / norm


def map_layer_loss(logits, points, gts, cfg: LossConfig):
    """logits (B,M,3), points (B,M,P,2) normalised; gts ``map_targets``' list or ``MapTargets``
    -> (cls, pts, dir) unweighted."""
    gt = gts if isinstance(gts, MapTargets) else stack_map_targets(gts)
    return map_loss(logits[None], points[None], gt, cfg)


# ---------------------------------------------------------------- motion and planning
def step_offsets(positions: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
    """positions (...,T,2) -> per-step displacements (...,T,2) from ``start`` (...,2) (default the origin)."""
    first = positions[..., :1, :] if start is None else positions[..., :1, :] - start[..., None, :]
    return torch.cat([first, positions[..., 1:, :] - positions[..., :-1, :]], -2)


def flat_matches(matches, box_mask: torch.Tensor, device) -> Matched:
    """Per-sample (pred_idx, gt_idx into the valid GT) pairs and box_mask (B,G) -> ``Matched``."""
    valid = box_mask.cpu().numpy()
    parts = [(np.full(len(r), i), r.cpu().numpy(), np.flatnonzero(valid[i])[c.cpu().numpy()]) for i, (r, c) in enumerate(matches)]
    flat = np.concatenate([np.stack(p).astype(np.int64).reshape(3, -1) for p in parts] or [np.zeros((3, 0), np.int64)], 1)
    return Matched(*torch.from_numpy(flat).to(device).unbind(0))


def motion_loss(trajs_rel, scores, matches, targets: Targets, cfg: LossConfig):
    """trajs_rel (B,Q,K,T,2) positions relative to the agent centre; scores (B,Q,K) logits; matches
    from the last detection layer, per sample (pred_idx, gt_idx into the valid GT) or a flat
    ``Matched``. Returns (reg, cls), unweighted.

    As VAD: the best mode has the smallest distance to the GT at the endpoint: with
    ``motion_best_mode_at="final"`` (VAD's ``get_best_fut_preds``) the final step's distance times
    its mask, so an agent whose final step is invalid gets mode 0 (argmin of zeros) and every
    matched agent gets a mode target; with "last_valid" each agent's last valid step, and agents
    with no valid step get none. L1 on that mode (offsets or positions, ``cfg.trajectory_target``)
    over valid steps; mode focal loss over every query (one-hot best mode as above, all-zero
    otherwise); both divided by the number of matched agents (at least 1).
    """
    t = trajs_rel.shape[3]
    m = matches if isinstance(matches, Matched) else flat_matches(matches, targets.box_mask, trajs_rel.device)
    cls_target = torch.zeros_like(scores)
    norm = max(len(m.pred), 1)
    bi, rows, g = m
    mask = targets.agent_future_mask[bi, g]  # (n,T)
    if cfg.motion_best_mode_at == "last_valid":
        keep = mask.any(-1)
        bi, rows, g, mask = bi[keep], rows[keep], g[keep], mask[keep]
    n = len(rows)
    if n == 0:
        return trajs_rel.new_zeros(()), sigmoid_focal_sum(scores, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm
    gt = targets.agent_future[bi, g] - targets.boxes[bi, g, None, :2]  # (n,T,2) relative positions
    pred = trajs_rel[bi, rows]  # (n,K,T,2)
    if cfg.motion_best_mode_at == "final":
        last = torch.full((n,), t - 1, dtype=torch.long, device=mask.device)
    else:
        last = (mask.float() * torch.arange(1, t + 1, device=mask.device)).argmax(-1)
    ar = torch.arange(n, device=mask.device)
    end_err = torch.linalg.norm(pred[ar, :, last] - gt[ar, last][:, None], dim=-1)
    end_err = torch.where(mask[ar, last][:, None], end_err, torch.zeros_like(end_err))
    best = end_err.detach().argmin(-1)  # ties (an invalid final step): the first mode, as torch.argmin
    chosen = pred[ar, best]
    if cfg.trajectory_target == "offsets":
        chosen, gt = step_offsets(chosen), step_offsets(gt)
    reg_sum = ((chosen - gt).abs() * mask[..., None]).sum()
    cls_target[bi, rows, best] = 1.0
    return reg_sum / norm, sigmoid_focal_sum(scores, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm


def planning_imitation(plan: torch.Tensor, ego_future: torch.Tensor, mask: torch.Tensor, target: str = "offsets",
                       weight: torch.Tensor | None = None) -> torch.Tensor:
    """plan, ego_future (B,T,2) positions (m) of the commanded head and the GT; mask (B,T);
    weight (B,) per frame or None. Mean |diff| over valid (step, coordinate) entries (weighted),
    on per-step offsets (VAD) or positions. The ``plan_l1_norm="commanded_valid"`` variant (ours
    before; VAD: ``planning_imitation_all_heads``)."""
    if target == "offsets":
        plan, ego_future = step_offsets(plan), step_offsets(ego_future)
    m = mask.to(plan.dtype)[..., None]
    if weight is not None:
        m = m * weight.to(plan.dtype)[:, None, None]
    return ((plan - ego_future).abs() * m).sum() / (2.0 * m.sum()).clamp(min=1.0)


def planning_imitation_all_heads(plan_all: torch.Tensor, ego_future: torch.Tensor, mask: torch.Tensor, command: torch.Tensor,
                                 target: str = "offsets", weight: torch.Tensor | None = None) -> torch.Tensor:
    """plan_all (B,C,T,2) positions (m) of every command head; ego_future (B,T,2); mask (B,T);
    command (B,) int64; weight (B,) per frame or None. As VAD's ``loss_plan_reg``: L1 against the
    GT repeated over the heads, weight = one-hot(command) x step mask (x the frame's weight),
    mmdet's mean over all B*C*T*2 entries."""
    if target == "offsets":
        plan_all, ego_future = step_offsets(plan_all), step_offsets(ego_future)
    onehot = F.one_hot(command.long(), plan_all.shape[1]).to(plan_all.dtype)  # (B,C)
    if weight is not None:
        onehot = onehot * weight.to(plan_all.dtype)[:, None]
    w = onehot[:, :, None, None] * mask.to(plan_all.dtype)[:, None, :, None]  # (B,C,T,1)
    diff = (plan_all - ego_future[:, None]).abs()
    return (diff * w).sum() / diff.numel()


def masked_step_mean(per_step: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(per_step.dtype)
    return (per_step * m).sum() / m.sum().clamp(min=1.0)


def cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def segments_intersect(p0, p1, q0, q1) -> torch.Tensor:
    """Segments p0-p1 and q0-q1 (...,2), broadcast -> (...) bool, as VAD's ``segments_intersect``:
    both line parameters in [0, 1] (touching counts); parallel or degenerate pairs never do."""
    d1, d2, w = p1 - p0, q1 - q0, q0 - p0
    det = cross2(d1, d2)
    safe = torch.where(det == 0, torch.ones_like(det), det)
    t1, t2 = cross2(w, d2) / safe, cross2(w, d1) / safe
    return (det != 0) & (t1 >= 0) & (t1 <= 1) & (t2 >= 0) & (t2 <= 1)


def instance_distance(plan, map_points_m, keep) -> torch.Tensor:
    """plan (B,T,2); map_points_m (B,M,P,2); keep (B,M) bool -> (B,T,M): each step's distance (m)
    to the nearest point of each kept instance, inf for the others."""
    dist = torch.linalg.norm(plan[:, :, None, None, :] - map_points_m[:, None], dim=-1)  # (B,T,M,P)
    return dist.masked_fill(~keep[:, None, :, None], float("inf")).min(-1)[0]


@torch.no_grad()
def boundary_crossed(plan, map_points_m, keep, instance_dist=None) -> torch.Tensor:
    """plan (B,T,2); map_points_m (B,M,P,2); keep (B,M) bool (the boundaries in use) -> (B,T) bool,
    True from the first step on whose segment (from the previous step; from the origin for the
    first) intersects a segment of the boundary nearest to that step's position (VAD's
    ``plan_map_bound_loss``: only that nearest instance is tested). ``instance_dist`` (B,T,M):
    ``instance_distance`` of the same inputs, when the caller has it already."""
    b = plan.shape[0]
    if instance_dist is None:
        instance_dist = instance_distance(plan, map_points_m, keep)
    nearest = map_points_m[torch.arange(b, device=plan.device)[:, None], instance_dist.argmin(-1)]  # (B,T,P,2)
    start = torch.cat([torch.zeros_like(plan[:, :1]), plan[:, :-1]], 1)
    hit = segments_intersect(start[:, :, None], plan[:, :, None], nearest[:, :, :-1], nearest[:, :, 1:]).any(-1)
    hit &= keep.any(-1)[:, None]
    return hit.cummax(1)[0]


def ego_boundary_loss(plan, map_points_m, boundary_score, mask, threshold=0.5, margin=1.0, crossing_rule=True):
    """plan (B,T,2); map_points_m (B,M,P,2) metres; boundary_score (B,M) in [0,1]; mask (B,T).
    Per step max(0, margin - distance to the nearest point of a boundary with score >= threshold);
    with ``crossing_rule`` 0 from the step on where the plan crosses a boundary (``boundary_crossed``)."""
    keep = boundary_score >= threshold
    per_instance = instance_distance(plan, map_points_m, keep)  # (B,T,M)
    per_step = F.relu(margin - per_instance.min(-1)[0])
    if crossing_rule:
        crossed = boundary_crossed(plan.detach(), map_points_m.detach(), keep, per_instance.detach())
        per_step = per_step.masked_fill(crossed, 0.0)
    return masked_step_mean(per_step, mask)


def ego_agent_collision_loss(plan, agent_trajs, agent_is_vehicle, mask, radius=3.0, x_thresh=1.5, y_thresh=3.0):
    """plan (B,T,2); agent_trajs (B,Q,T,2) metres (each agent's most likely mode); agent_is_vehicle
    (B,Q) bool (a predicted vehicle with score >= threshold); mask (B,T).

    As VAD's ``plan_col_loss``: per step, among the vehicles within ``radius``, the smallest |dx|
    and the smallest |dy| give max(0, x_thresh - min|dx|) and max(0, y_thresh - min|dy|); the
    loss is the mean over valid (step, axis) entries (so a step's term is their average)."""
    delta = (plan[:, None] - agent_trajs).abs()  # (B,Q,T,2)
    close = (torch.linalg.norm(plan[:, None] - agent_trajs, dim=-1) <= radius) & agent_is_vehicle[:, :, None]
    far = torch.full_like(delta, 1e6)
    nearest = torch.where(close[..., None], delta, far).min(1)[0]  # (B,T,2)
    pen = torch.stack([F.relu(x_thresh - nearest[..., 0]), F.relu(y_thresh - nearest[..., 1])], -1)
    return masked_step_mean(pen.mean(-1), mask)


def wrap_half_pi(angle: torch.Tensor) -> torch.Tensor:
    """|angle| folded to [0, pi/2]: lanes have no direction, so a heading opposite to a lane counts as aligned."""
    a = torch.atan2(angle.sin(), angle.cos()).abs()
    return torch.where(a > math.pi / 2, math.pi - a, a)


def ego_lane_direction_loss(plan, map_points_m, divider_score, mask, threshold=0.5, radius=2.0, static_m=STATIC_PATH_M):
    """plan (B,T,2); map_points_m (B,M,P,2); divider_score (B,M); mask (B,T).

    As VAD's ``plan_map_dir_loss``: the plan's heading at step t is that of pos_t -> pos_t+1 (the
    last step repeats the one before); the lane's is that of the nearest divider point (score >=
    threshold) to its next point. Per step |heading difference| folded to [0, pi/2], counted only
    where that point lies within ``radius`` (inclusive, as VAD); 0 for a plan whose whole path is
    shorter than ``static_m`` (a standing car has no heading). Mean over valid (sample, step)."""
    b, t, _ = plan.shape
    step = plan[:, 1:] - plan[:, :-1]
    step = torch.cat([step, step[:, -1:]], 1)  # (B,T,2)
    degenerate = torch.linalg.norm(step, dim=-1) < 1e-6  # atan2 has no gradient at (0, 0)
    safe = torch.where(degenerate[..., None], torch.tensor([0.0, 1.0], dtype=plan.dtype, device=plan.device), step)
    yaw_plan = torch.atan2(safe[..., 1], safe[..., 0])
    seg = map_points_m[:, :, 1:] - map_points_m[:, :, :-1]
    seg = torch.cat([seg, seg[:, :, -1:]], 2)  # the end point takes its last segment (folded, same as VAD's reversed one)
    yaw_lane = torch.atan2(seg[..., 1], seg[..., 0])  # (B,M,P)
    dist = torch.linalg.norm(plan[:, :, None, None, :] - map_points_m[:, None], dim=-1)  # (B,T,M,P)
    keep = (divider_score >= threshold)[:, None, :, None]
    nearest, idx = dist.masked_fill(~keep, float("inf")).flatten(2).min(-1)  # (B,T)
    lane = yaw_lane.flatten(1).gather(1, idx)
    moving = torch.linalg.norm(plan[:, -1] - plan[:, 0], dim=-1) >= static_m  # (B,)
    near = (nearest <= radius) & moving[:, None] & ~degenerate
    per_step = wrap_half_pi(yaw_plan - lane) * near.to(plan.dtype)
    return masked_step_mean(per_step, mask)


# ---------------------------------------------------------------- all together
def class_indices(classes) -> tuple[int, ...]:
    """Detection class names or indices (also as text: "0") -> indices into ``geometry.DETECTION_CLASSES``."""
    return tuple(DETECTION_CLASSES.index(c) if isinstance(c, str) and not c.isdigit() else int(c) for c in classes)


def constraint_inputs(outputs, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """What the constraint losses read from the final layer: map points in metres (B,M,P,2) and
    probabilities (B,M,3); each agent's most likely trajectory (B,Q,T,2) metres, the detected
    centre plus its relative mode; ``vehicle`` (B,Q) bool, a predicted ``cfg.collision_classes``
    with score >= threshold. Scores, thresholds and argmaxes carry no gradient; the points and
    trajectories do, into the map, box and motion heads, unless ``constraint_detach_perception``
    (VAD: no detach, ``PlanMapBoundLoss(perception_detach=False)``; ``loss_planning`` passes the
    live ``all_bbox_preds[-1][..., :2]`` and ``all_traj_preds[-1]``)."""
    detach = cfg.constraint_detach_perception
    map_pts = outputs.map_points[-1].detach() if detach else outputs.map_points[-1]
    centre = outputs.det_boxes[-1][..., :2]
    rel = outputs.motion_trajs_rel
    if detach:
        centre, rel = centre.detach(), rel.detach()
    score, label = outputs.det_logits[-1].detach().sigmoid().max(-1)
    vehicle = torch.isin(label, torch.tensor(class_indices(cfg.collision_classes), device=label.device))
    vehicle &= score >= cfg.constraint_score_threshold
    best_mode = outputs.motion_scores.detach().argmax(-1)  # (B,Q)
    rel = rel.gather(2, best_mode[:, :, None, None, None].expand(-1, -1, 1, *rel.shape[3:])).squeeze(2)
    return {"map_m": denormalize_xy(map_pts), "map_prob": outputs.map_logits[-1].detach().sigmoid(),
            "agent_traj": centre[:, :, None, :] + rel, "vehicle": vehicle}


def planning_terms(outputs, targets: Targets, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """VAD's planning terms, weighted: imitation (L1 on the commanded head, or every head) and
    the ego-boundary, ego-agent collision and lane-direction constraints, in that order. Shared by
    every planner whose outputs carry ``plan`` (B, 6, 2), ``plan_all``, ``command`` and the
    constraint inputs."""
    dev = outputs.plan.device
    terms = {}
    mask = targets.ego_future_mask.to(dev)
    plan = outputs.plan
    if cfg.plan_l1_norm == "all_heads":
        imitation = planning_imitation_all_heads(outputs.plan_all, targets.ego_future, mask, outputs.command, cfg.trajectory_target,
                                                 targets.plan_weight)
    else:
        imitation = planning_imitation(plan, targets.ego_future, mask, cfg.trajectory_target, targets.plan_weight)
    terms["plan_imitation"] = cfg.plan_imitation * imitation
    c = constraint_inputs(outputs, cfg)
    terms["plan_boundary"] = cfg.plan_boundary * ego_boundary_loss(plan, c["map_m"], c["map_prob"][..., BOUNDARY], mask, cfg.constraint_score_threshold, cfg.boundary_margin_m, cfg.boundary_crossing_rule)
    terms["plan_collision"] = cfg.plan_collision * ego_agent_collision_loss(plan, c["agent_traj"], c["vehicle"], mask, cfg.collision_radius_m, cfg.collision_x_m, cfg.collision_y_m)
    terms["plan_lane_dir"] = cfg.plan_lane_dir * ego_lane_direction_loss(plan, c["map_m"], c["map_prob"][..., DIVIDER], mask, cfg.constraint_score_threshold, cfg.lane_radius_m)
    return terms


def vad_loss(outputs, targets: Targets, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """Every weighted term by name, plus "total" (a scalar)."""
    terms = {}
    cls, box, _, last_matches = detection_loss(outputs.det_logits, outputs.det_boxes, targets, cfg)
    terms["det_cls"], terms["det_box"] = cfg.det_cls * cls, cfg.det_box * box
    gt = batched_map_targets(targets, cfg.map_polygon_both_directions)
    cls, pts, dirn = map_loss(outputs.map_logits, outputs.map_points, gt, cfg)
    terms["map_cls"], terms["map_pts"], terms["map_dir"] = cfg.map_cls * cls, cfg.map_pts * pts, cfg.map_dir * dirn
    reg, mcls = motion_loss(outputs.motion_trajs_rel, outputs.motion_scores, last_matches, targets, cfg)
    terms["motion_reg"] = cfg.motion_reg * reg
    terms["motion_cls"] = cfg.motion_cls * mcls
    terms.update(planning_terms(outputs, targets, cfg))
    terms["total"] = sum(terms.values())
    return terms
