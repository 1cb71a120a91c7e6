"""The vectorised VAD losses (causalvad/model/losses.py) against a verbatim copy of the per-sample
implementation they replaced: every ``vad_loss`` term and the gradients w.r.t. the outputs, on
random batches with empty samples, polygons, partially invalid futures and every loss option."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from causalvad.data.batch import Targets
from causalvad.geometry import denormalize_xy, normalize_xy
from causalvad.model import losses as L
from causalvad.model.box_code import encode_boxes
from causalvad.model.config import LossConfig
from causalvad.model.losses import (  # the planning terms are not looped: shared with the new code
    BOUNDARY,
    DIVIDER,
    constraint_inputs,
    ego_agent_collision_loss,
    ego_boundary_loss,
    ego_lane_direction_loss,
    planning_imitation,
    planning_imitation_all_heads,
)
from causalvad.model.matching import is_closed, order_indices


# ------------------------------------------------ reference: verbatim per-sample code (git HEAD: matching.py, then losses.py)
EPS = 1e-12
CLOSED_TOL_M = 1e-3


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """logits (N,C), labels (G,) -> cost (N,G)."""
    p = logits.sigmoid()
    neg = -(1 - p + EPS).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + EPS).log() * alpha * (1 - p).pow(gamma)
    return pos[:, labels] - neg[:, labels]


def hungarian(cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cost (N,G) -> (pred_idx, gt_idx), each (min(N,G),) int64, minimising the total cost."""
    if cost.numel() == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    rows, cols = linear_sum_assignment(cost.detach().cpu().double().numpy())
    return torch.as_tensor(rows, dtype=torch.long), torch.as_tensor(cols, dtype=torch.long)


@torch.no_grad()
def match_detection(logits, box_code, gt_labels, gt_code, cls_weight=2.0, box_weight=0.25, alpha=0.25, gamma=2.0):
    """One sample: logits (Q,C), box_code (Q,10), gt_labels (G,), gt_code (G,10) -> (pred_idx, gt_idx)."""
    if gt_labels.numel() == 0:
        return hungarian(logits.new_zeros(logits.shape[0], 0))
    cost = cls_weight * focal_cost(logits, gt_labels, alpha, gamma) + box_weight * torch.cdist(box_code[:, :8], gt_code[:, :8], p=1)
    return hungarian(cost)


def padded_orders(polylines: torch.Tensor, closed_tol: float = CLOSED_TOL_M, both_directions: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """polylines (G,P,2) -> orders (G,O,P,2), valid (G,O) bool. O = P-1 (19 for P = 20, as VAD's
    v2 targets; 2(P-1) with ``both_directions``) when any polyline is closed, else 2; an open
    polyline's extra slots repeat its first order and are marked invalid (VAD pads them with
    -10000, which no prediction can match).

    VAD's v2 shifts a polygon's *original* vertices and resamples each shifted ring (a random 19
    of the shifts when it has more than 19 vertices); our sample contract keeps only the 20
    evenly resampled points, whose 19 shifts are the even resamplings starting at each of them.
    """
    g, p = polylines.shape[:2]
    closed = is_closed(polylines, closed_tol)
    if not bool(closed.any()):
        idx = order_indices(p, False).to(polylines.device)
        return polylines[:, idx], torch.ones(g, 2, dtype=torch.bool, device=polylines.device)
    closed_idx = order_indices(p, True, both_directions).to(polylines.device)  # (O,P)
    o = closed_idx.shape[0]
    open_idx = torch.arange(p, device=polylines.device).expand(o, p).clone()
    open_idx[1] = open_idx[1].flip(0)
    idx = torch.where(closed[:, None, None], closed_idx[None], open_idx[None])  # (G,O,P)
    orders = torch.gather(polylines[:, None].expand(g, o, p, 2), 2, idx[..., None].expand(g, o, p, 2))
    valid = closed[:, None] | (torch.arange(o, device=polylines.device) < 2)[None]
    return orders, valid


def ordered_points_cost(pred_points: torch.Tensor, gt_orders: torch.Tensor, gt_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """pred (M,P,2), gt_orders (G,O,P,2), gt_valid (G,O) -> cost (M,G) = min over valid orders of the
    summed L1, and the best order index (M,G)."""
    m = pred_points.shape[0]
    g, o = gt_orders.shape[:2]
    dist = torch.cdist(pred_points.reshape(m, -1), gt_orders.reshape(g * o, -1), p=1).view(m, g, o)
    dist = dist.masked_fill(~gt_valid[None], float("inf"))
    cost, best = dist.min(-1)
    return cost, best


@torch.no_grad()
def match_map(logits, points, gt_labels, gt_orders, gt_valid, cls_weight=2.0, pts_weight=1.0, alpha=0.25, gamma=2.0):
    """One sample: logits (M,3), points (M,P,2) normalised, gt_labels (G,), gt_orders (G,O,P,2)
    normalised -> (pred_idx, gt_idx, order_idx) with order_idx the best GT order of each pair."""
    if gt_labels.numel() == 0:
        e = torch.zeros(0, dtype=torch.long)
        return e, e, e
    pts_cost, best = ordered_points_cost(points, gt_orders, gt_valid)
    cost = cls_weight * focal_cost(logits, gt_labels, alpha, gamma) + pts_weight * pts_cost
    rows, cols = hungarian(cost)
    return rows, cols, best[rows.to(best.device), cols.to(best.device)].cpu()


def sigmoid_focal_sum(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Sum over all entries of the sigmoid focal loss (RetinaNet): logits, targets same shape, targets in {0,1}."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return (alpha_t * (1 - p_t).pow(gamma) * ce).sum()


# ---------------------------------------------------------------- detection
def detection_layer_loss(logits, boxes, targets: Targets, cfg: LossConfig):
    """One decoder layer: logits (B,Q,C), boxes (B,Q,10) -> (cls, box, matches) unweighted;
    matches is a list of (pred_idx, gt_idx) per sample."""
    b, q, c = logits.shape
    cls_target = torch.zeros_like(logits)
    code_w = logits.new_tensor(cfg.det_code_weights)
    box_sum = logits.new_zeros(())
    matches, num_pos = [], 0
    for i in range(b):
        valid = targets.box_mask[i]
        labels = targets.labels[i][valid]
        gt_code = encode_boxes(targets.boxes[i][valid], targets.velocities[i][valid])
        rows, cols = match_detection(logits[i], boxes[i], labels, gt_code, cfg.det_match_cls, cfg.det_match_box, cfg.focal_alpha, cfg.focal_gamma)
        rows, cols = rows.to(logits.device), cols.to(logits.device)
        matches.append((rows, cols))
        num_pos += len(rows)
        cls_target[i, rows, labels[cols]] = 1.0
        box_sum = box_sum + ((boxes[i, rows] - gt_code[cols]).abs() * code_w).sum()
    norm = max(num_pos, 1)
    cls = sigmoid_focal_sum(logits, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm
    return cls, box_sum / norm, matches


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


def map_layer_loss(logits, points, gts, cfg: LossConfig):
    """logits (B,M,3), points (B,M,P,2) normalised -> (cls, pts, dir) unweighted."""
    cls_target = torch.zeros_like(logits)
    pts_sum = logits.new_zeros(())
    dir_sum = logits.new_zeros(())
    num_pos = 0
    for i, (labels, orders, valid) in enumerate(gts):
        rows, cols, best = match_map(logits[i], points[i], labels, orders, valid, cfg.map_match_cls, cfg.map_match_pts, cfg.focal_alpha, cfg.focal_gamma)
        rows, cols, best = rows.to(logits.device), cols.to(logits.device), best.to(logits.device)
        num_pos += len(rows)
        cls_target[i, rows, labels[cols]] = 1.0
        gt_pts = orders[cols, best]  # (n,P,2)
        pred = points[i, rows]
        pts_sum = pts_sum + (pred - gt_pts).abs().sum()
        dir_sum = dir_sum + direction_loss_sum(denormalize_xy(pred), denormalize_xy(gt_pts))
    norm = max(num_pos, 1)
    return sigmoid_focal_sum(logits, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm, pts_sum / norm, dir_sum / norm


# ---------------------------------------------------------------- motion and planning
def step_offsets(positions: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
    """positions (...,T,2) -> per-step displacements (...,T,2) from ``start`` (...,2) (default the origin)."""
    first = positions[..., :1, :] if start is None else positions[..., :1, :] - start[..., None, :]
    return torch.cat([first, positions[..., 1:, :] - positions[..., :-1, :]], -2)


def motion_loss(trajs_rel, scores, matches, targets: Targets, cfg: LossConfig):
    """trajs_rel (B,Q,K,T,2) positions relative to the agent centre; scores (B,Q,K) logits; matches
    from the last detection layer. Returns (reg, cls), unweighted.

    As VAD: the best mode has the smallest distance to the GT at the endpoint: with
    ``motion_best_mode_at="final"`` (VAD's ``get_best_fut_preds``) the final step's distance times
    its mask, so an agent whose final step is invalid gets mode 0 (argmin of zeros) and every
    matched agent gets a mode target; with "last_valid" each agent's last valid step, and agents
    with no valid step get none. L1 on that mode (offsets or positions, ``cfg.trajectory_target``)
    over valid steps; mode focal loss over every query (one-hot best mode as above, all-zero
    otherwise); both divided by the number of matched agents (at least 1).
    """
    b, q, k, t, _ = trajs_rel.shape
    cls_target = torch.zeros_like(scores)
    reg_sum = trajs_rel.new_zeros(())
    num_pos = 0
    for i, (rows, cols) in enumerate(matches):
        num_pos += len(rows)
        if len(rows) == 0:
            continue
        g = torch.nonzero(targets.box_mask[i], as_tuple=False).squeeze(-1)[cols]
        mask = targets.agent_future_mask[i, g]  # (n,T)
        keep = mask.any(-1) if cfg.motion_best_mode_at == "last_valid" else torch.ones_like(mask[:, 0])
        if not keep.any():
            continue
        g, rows, mask = g[keep], rows[keep], mask[keep]
        n = len(rows)
        gt = targets.agent_future[i, g] - targets.boxes[i, g, None, :2]  # (n,T,2) relative positions
        pred = trajs_rel[i, rows]  # (n,K,T,2)
        if cfg.motion_best_mode_at == "final":
            last = torch.full((n,), t - 1, dtype=torch.long, device=mask.device)
        else:
            last = (mask.float() * torch.arange(1, t + 1, device=mask.device)).argmax(-1)
        end_err = torch.linalg.norm(pred[torch.arange(n), :, last] - gt[torch.arange(n), last][:, None], dim=-1)
        end_err = torch.where(mask[torch.arange(n), last][:, None], end_err, torch.zeros_like(end_err))
        best = end_err.detach().argmin(-1)  # ties (an invalid final step): the first mode, as torch.argmin
        chosen = pred[torch.arange(n), best]
        if cfg.trajectory_target == "offsets":
            chosen, gt = step_offsets(chosen), step_offsets(gt)
        reg_sum = reg_sum + ((chosen - gt).abs() * mask[..., None]).sum()
        cls_target[i, rows, best] = 1.0
    norm = max(num_pos, 1)
    return reg_sum / norm, sigmoid_focal_sum(scores, cls_target, cfg.focal_alpha, cfg.focal_gamma) / norm



def vad_loss(outputs, targets: Targets, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """Every weighted term by name, plus "total" (a scalar)."""
    dev = outputs.det_logits.device
    zero = outputs.det_logits.new_zeros(())
    terms = {k: zero for k in ("det_cls", "det_box", "map_cls", "map_pts", "map_dir")}
    last_matches = None
    for l in range(outputs.det_logits.shape[0]):
        cls, box, last_matches = detection_layer_loss(outputs.det_logits[l], outputs.det_boxes[l], targets, cfg)
        terms["det_cls"] = terms["det_cls"] + cfg.det_cls * cls
        terms["det_box"] = terms["det_box"] + cfg.det_box * box
    gts = map_targets(targets, cfg.map_polygon_both_directions)
    for l in range(outputs.map_logits.shape[0]):
        cls, pts, dirn = map_layer_loss(outputs.map_logits[l], outputs.map_points[l], gts, cfg)
        terms["map_cls"] = terms["map_cls"] + cfg.map_cls * cls
        terms["map_pts"] = terms["map_pts"] + cfg.map_pts * pts
        terms["map_dir"] = terms["map_dir"] + cfg.map_dir * dirn
    reg, mcls = motion_loss(outputs.motion_trajs_rel, outputs.motion_scores, last_matches, targets, cfg)
    terms["motion_reg"] = cfg.motion_reg * reg
    terms["motion_cls"] = cfg.motion_cls * mcls

    mask = targets.ego_future_mask.to(dev)
    plan = outputs.plan
    if cfg.plan_l1_norm == "all_heads":
        imitation = planning_imitation_all_heads(outputs.plan_all, targets.ego_future, mask, outputs.command, cfg.trajectory_target)
    else:
        imitation = planning_imitation(plan, targets.ego_future, mask, cfg.trajectory_target)
    terms["plan_imitation"] = cfg.plan_imitation * imitation
    c = constraint_inputs(outputs, cfg)
    terms["plan_boundary"] = cfg.plan_boundary * ego_boundary_loss(plan, c["map_m"], c["map_prob"][..., BOUNDARY], mask, cfg.constraint_score_threshold, cfg.boundary_margin_m, cfg.boundary_crossing_rule)
    terms["plan_collision"] = cfg.plan_collision * ego_agent_collision_loss(plan, c["agent_traj"], c["vehicle"], mask, cfg.collision_radius_m, cfg.collision_x_m, cfg.collision_y_m)
    terms["plan_lane_dir"] = cfg.plan_lane_dir * ego_lane_direction_loss(plan, c["map_m"], c["map_prob"][..., DIVIDER], mask, cfg.constraint_score_threshold, cfg.lane_radius_m)
    terms["total"] = sum(terms.values())
    return terms


# ------------------------------------------------ random batches
def random_targets(gen, n_boxes, n_map, polygons=0.3, scatter=False, dtype=torch.float32):
    """Padded Targets with per-sample counts (zeros allowed), polygons among the map elements,
    futures fully / partly / not valid; ``scatter``: the valid slots are not a prefix."""
    b, g, gm = len(n_boxes), max(max(n_boxes), 1), max(max(n_map), 1)
    r = lambda *s: torch.rand(*s, generator=gen, dtype=dtype)  # noqa: E731
    box_mask, map_mask = torch.zeros(b, g, dtype=torch.bool), torch.zeros(b, gm, dtype=torch.bool)
    for i in range(b):
        box_mask[i, torch.randperm(g, generator=gen)[: n_boxes[i]] if scatter else slice(0, n_boxes[i])] = True
        map_mask[i, torch.randperm(gm, generator=gen)[: n_map[i]] if scatter else slice(0, n_map[i])] = True
    boxes = torch.cat([(r(b, g, 2) - 0.5) * 60, r(b, g, 1) * 2, 0.5 + r(b, g, 3) * 4, (r(b, g, 1) - 0.5) * 6], -1)
    steps = (r(b, g, 6, 2) - 0.5) * 4
    future = boxes[:, :, None, :2] + steps.cumsum(2)
    kind = torch.randint(0, 4, (b, g, 1), generator=gen)  # all valid, a prefix, none, random
    prefix = torch.arange(6) < torch.randint(1, 6, (b, g, 1), generator=gen)
    fmask = torch.where(kind == 0, True, torch.where(kind == 1, prefix, torch.where(kind == 2, False, r(b, g, 6) > 0.5)))
    ang = torch.linspace(0, 2 * math.pi, 20, dtype=dtype)
    centre, radius = (r(b, gm, 1, 2) - 0.5) * 40, 2 + r(b, gm, 1, 1) * 8
    ring = centre + radius * torch.stack([ang.cos(), ang.sin()], -1)
    ring[:, :, -1] = ring[:, :, 0]
    line = (r(b, gm, 1, 2) - 0.5) * 50 + ((r(b, gm, 20, 2) - 0.5) * 6).cumsum(2)
    polylines = torch.where((r(b, gm, 1, 1) < polygons), ring, line)
    pad = lambda x, m, fill: torch.where(m.view(*m.shape, *[1] * (x.dim() - 2)), x, torch.full_like(x, fill))  # noqa: E731
    return Targets(
        boxes=pad(boxes, box_mask, 0.0), velocities=pad((r(b, g, 2) - 0.5) * 10, box_mask, 0.0),
        labels=pad(torch.randint(0, 10, (b, g), generator=gen), box_mask, -1), box_mask=box_mask,
        agent_future=pad(future, box_mask, 0.0), agent_future_yaw=torch.zeros(b, g, 6, dtype=dtype),
        agent_future_mask=fmask & box_mask[..., None], map_polylines=pad(polylines, map_mask, 0.0),
        map_labels=pad(torch.randint(0, 3, (b, gm), generator=gen), map_mask, -1), map_mask=map_mask,
        ego_future=((r(b, 6, 2) - 0.5) * 4).cumsum(1), ego_future_mask=r(b, 6) > 0.2,
    )


def random_outputs(gen, t: Targets, layers=2, q=12, m=8, k=3):
    """Leaf outputs: some queries sit near a GT box / map element (one in a shifted or reversed
    order), so matches and best orders are not trivial."""
    b, dtype = t.boxes.shape[0], t.boxes.dtype
    r = lambda *s: torch.rand(*s, generator=gen, dtype=dtype)  # noqa: E731
    n = lambda *s: torch.randn(*s, generator=gen, dtype=dtype)  # noqa: E731
    boxes = n(layers, b, q, 10) * 3
    g = min(t.boxes.shape[1], q)
    boxes[:, :, :g] = encode_boxes(t.boxes, t.velocities)[:, :g] + n(layers, b, g, 10) * 0.3
    gts = normalize_xy(t.map_polylines)
    pts = r(layers, b, m, 20, 2)
    gm = min(gts.shape[1], m)
    shift = torch.randint(0, 19, (1,), generator=gen).item()
    near = torch.cat([gts[:, :gm, shift:-1], gts[:, :gm, :shift], gts[:, :gm, shift:shift + 1]], 2)  # a ring's shift
    near = near.flip(2) if r(1).item() < 0.5 else near
    pts[:, :, :gm] = near + n(layers, b, gm, 20, 2) * 0.01
    plan_all = n(b, 3, 6, 2).cumsum(2)
    command = torch.randint(0, 3, (b,), generator=gen)
    leaves = dict(det_logits=n(layers, b, q, 10) * 2, det_boxes=boxes, map_logits=n(layers, b, m, 3) * 2, map_points=pts,
                  motion_trajs_rel=n(b, q, k, 6, 2).cumsum(3), motion_scores=n(b, q, k), plan_all=plan_all)
    return SimpleNamespace(**{key: v.requires_grad_(True) for key, v in leaves.items()}, command=command)


GRAD_FIELDS = ("det_logits", "det_boxes", "map_logits", "map_points", "motion_trajs_rel", "motion_scores", "plan_all")


def compare(out, targets, cfg, rtol=1e-5):
    """vad_loss terms and every leaf gradient, new vs reference."""
    results = []
    for fn in (L.vad_loss, vad_loss):
        for name in GRAD_FIELDS:
            getattr(out, name).grad = None
        out.plan = out.plan_all[torch.arange(len(out.command)), out.command]  # the commanded head, per call
        terms = fn(out, targets, cfg)
        terms["total"].backward()
        results.append((terms, {name: getattr(out, name).grad.clone() for name in GRAD_FIELDS}))
    (new, new_g), (ref, ref_g) = results
    assert new.keys() == ref.keys()
    for key in ref:
        torch.testing.assert_close(new[key], ref[key], rtol=rtol, atol=1e-7, msg=lambda s: f"{key}: {s}")
    for name in GRAD_FIELDS:
        scale = ref_g[name].abs().max().item() + 1e-12
        torch.testing.assert_close(new_g[name], ref_g[name], rtol=rtol, atol=rtol * scale, msg=lambda s: f"d/d {name}: {s}")
    return ref


CASES = [  # (boxes per sample, map elements per sample, polygon fraction, scattered masks)
    ([3, 0, 5, 1], [4, 2, 0, 3], 0.3, False),
    ([0, 0], [0, 0], 0.0, False),          # nothing to match anywhere
    ([12, 7, 2], [8, 1, 5], 0.0, False),   # as many GT as queries; only open polylines
    ([4, 6, 1, 3, 0], [3, 6, 2, 0, 4], 1.0, True),
    ([15, 3], [10, 2], 0.5, False),        # more GT than queries (12) and map queries (8)
]


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("best_at", ["final", "last_valid"])
@pytest.mark.parametrize("target", ["offsets", "positions"])
def test_vad_loss_matches_the_per_sample_reference(case, best_at, target):
    n_boxes, n_map, polygons, scatter = CASES[case]
    for seed in range(3):
        gen = torch.Generator().manual_seed(seed + 10 * case)
        t = random_targets(gen, n_boxes, n_map, polygons, scatter)
        for both in (False, True):
            cfg = LossConfig(motion_best_mode_at=best_at, trajectory_target=target, map_polygon_both_directions=both,
                             plan_l1_norm=("all_heads", "commanded_valid")[seed % 2])
            ref = compare(random_outputs(gen, t), t, cfg)
            assert all(torch.isfinite(v) for v in ref.values())


def test_vad_loss_matches_in_float64():
    gen = torch.Generator().manual_seed(5)
    t = random_targets(gen, [3, 0, 6], [5, 0, 2], 0.5, dtype=torch.float64)
    compare(random_outputs(gen, t), t, LossConfig(motion_best_mode_at="last_valid"), rtol=1e-10)


def test_matches_and_best_orders_equal_the_per_sample_matchers():
    cfg = LossConfig()
    for seed in range(20):
        gen = torch.Generator().manual_seed(seed)
        t = random_targets(gen, [5, 0, 9, 2], [6, 3, 0, 7], 0.4, scatter=seed % 2 == 1)
        out = random_outputs(gen, t, layers=3, q=16, m=10)
        pairs = L.detection_loss(out.det_logits, out.det_boxes, t, cfg)[2]
        for i, (rows, cols) in enumerate(pairs):
            v = t.box_mask[i]
            want = match_detection(out.det_logits[-1, i], out.det_boxes[-1, i], t.labels[i][v], encode_boxes(t.boxes[i][v], t.velocities[i][v]))
            assert torch.equal(rows, want[0]) and torch.equal(cols, want[1])
        gt = L.batched_map_targets(t)
        cost, best = L.map_cost(out.map_logits, out.map_points, gt.labels, gt.orders, gt.valid)
        m = L.hungarian_batched(cost, gt.mask)
        assert [len(i) for i in m.index] == [len(m.pred)] * 2
        for s, (labels, orders, valid) in enumerate(map_targets(t) * 3):
            layer, i = divmod(s, len(t.boxes))
            rows, cols, order = match_map(out.map_logits[layer, i], out.map_points[layer, i], labels, orders, valid)
            assert m.pairs[s][0].tolist() == rows.tolist() and m.pairs[s][1].tolist() == cols.tolist()
            gpad = torch.nonzero(gt.mask[i]).squeeze(-1)[cols]
            assert best[layer, i, rows, gpad].tolist() == order.tolist()


def test_map_layer_loss_takes_the_per_sample_list_or_the_batched_targets():
    gen = torch.Generator().manual_seed(3)
    t = random_targets(gen, [1, 1], [3, 0], 0.5)
    out = random_outputs(gen, t)
    cfg = LossConfig()
    ref = map_layer_loss(out.map_logits[0], out.map_points[0], map_targets(t), cfg)
    for gts in (L.map_targets(t), L.batched_map_targets(t)):
        for a, b in zip(L.map_layer_loss(out.map_logits[0], out.map_points[0], gts, cfg), ref):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_motion_loss_takes_per_sample_matches():
    gen = torch.Generator().manual_seed(4)
    t = random_targets(gen, [4, 0, 3], [1, 1, 1], scatter=True)
    out = random_outputs(gen, t)
    cfg = LossConfig(motion_best_mode_at="last_valid")
    _, _, pairs, flat = L.detection_loss(out.det_logits, out.det_boxes, t, cfg)
    want = motion_loss(out.motion_trajs_rel, out.motion_scores, pairs, t, cfg)
    for matches in (pairs, flat):
        for a, b in zip(L.motion_loss(out.motion_trajs_rel, out.motion_scores, matches, t, cfg), want):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_smoke_model_outputs_match_the_reference():
    from causalvad.engine.run_config import run_preset
    from causalvad.data.batch import collate
    from causalvad.engine.build import build_model
    from causalvad.model.toy_samples import toy_sample

    torch.manual_seed(0)
    cfg = run_preset("smoke")
    model = build_model(cfg)
    samples = [toy_sample(i, num_boxes=n) for i, n in enumerate((3, 0, 5, 1))]
    samples[1].map_polylines[1, -1] = samples[1].map_polylines[1, 0]  # one polygon
    samples[2].agent_future_mask[1:, 3:] = False
    batch = collate(samples)
    out = model(batch.inputs)
    leaves = SimpleNamespace(**{f: getattr(out, f).detach().requires_grad_(True) for f in GRAD_FIELDS}, command=out.command)
    for best_at in ("final", "last_valid"):
        for target in ("offsets", "positions"):
            compare(leaves, batch.targets, dataclasses.replace(cfg.model.loss, motion_best_mode_at=best_at, trajectory_target=target))
