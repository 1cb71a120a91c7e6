"""Hungarian matching (scipy) for detection and map, and the map's order-invariant targets.

Detection cost (VAD / BEVFormer ``HungarianAssigner3D``): ``cls_w * focal_cost + box_w * L1`` where
the L1 runs over the first 8 dims of the box code (cx, cy, log w, log l, cz, log h, sin, cos).
Map cost (VAD ``MapHungarianAssigner3D``): ``cls_w * focal_cost + pts_w * min over GT orders of
the L1 distance between the flattened normalised points`` (summed over the P x 2 values); the
order achieving the minimum is the one the point losses use. The GT orders follow VAD-tiny's
``map_gt_shift_pts_pattern='v2'``: an open polyline in its two directions, a polygon in its
P-1 cyclic shifts, one direction (``padded_orders``).

The per-sample ``match_detection`` / ``match_map`` have batched forms for the losses:
``detection_cost`` / ``map_cost`` build the cost of every (layer, sample) at once against padded
GT, and ``hungarian_batched`` runs scipy per slice on its valid columns. The formulas are the
same; a batched ``sigmoid`` may round a value's last bit differently from a per-sample one
(PyTorch's vector and scalar paths), which changes a match only on an exact tie.

Focal cost (mmdet ``FocalLossCost``), p = sigmoid(logit) of the GT class:
  pos = -log(p + eps) * alpha * (1 - p)^gamma, neg = -log(1 - p + eps) * (1 - alpha) * p^gamma,
  cost = pos - neg.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from causalvad.data.batch import Targets
from causalvad.geometry import normalize_xy

EPS = 1e-12
CLOSED_TOL_M = 1e-3  # a polyline whose first and last points are this close (metres) is a polygon


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """logits (...,N,C), labels (...,G) int64 -> cost (...,N,G); leading dims broadcast (e.g. logits
    (L,B,Q,C) of every layer against labels (B,G)); padding labels (-1) give class 0's cost."""
    p = logits.sigmoid()
    neg = -(1 - p + EPS).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + EPS).log() * alpha * (1 - p).pow(gamma)
    lead = torch.broadcast_shapes(logits.shape[:-2], labels.shape[:-1])
    idx = labels.clamp(min=0).unsqueeze(-2).expand(*lead, logits.shape[-2], labels.shape[-1])
    shape = (*lead, *logits.shape[-2:])
    return pos.expand(shape).gather(-1, idx) - neg.expand(shape).gather(-1, idx)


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


class BatchedMatches(NamedTuple):
    """Hungarian matches of a stack of cost matrices (..., N, G), flat over all matched pairs:
    ``index`` the leading-dim indices (one (n,) int64 array per leading dim, e.g. layer and sample),
    ``pred`` (n,) and ``gt`` (n,) the padded GT index; ``pairs`` per flattened slice (pred_idx,
    gt_idx) with gt_idx into that slice's valid GT, in order (as ``hungarian`` on the valid columns)."""

    index: tuple
    pred: np.ndarray
    gt: np.ndarray
    pairs: list


def hungarian_batched(cost: torch.Tensor, gt_valid: torch.Tensor) -> BatchedMatches:
    """cost (...,N,G); gt_valid (...,G) bool, broadcast over cost's leading dims -> ``BatchedMatches``.
    The cost moves to the CPU (float64) once; each slice is cut to its valid columns and solved
    by scipy as ``hungarian`` solves that cut matrix."""
    lead, (n, g) = cost.shape[:-2], cost.shape[-2:]
    c = cost.detach().cpu().double().numpy().reshape(-1, n, g)
    v = np.broadcast_to(gt_valid.cpu().numpy(), (*lead, g)).reshape(-1, g)
    empty = np.zeros(0, dtype=np.int64)
    pairs, slices, preds, gts = [], [], [], []
    for s in range(c.shape[0]):
        cols_valid = np.flatnonzero(v[s])
        sub = c[s][:, cols_valid]
        rows, cols = linear_sum_assignment(sub) if sub.size else (empty, empty)
        rows, cols = rows.astype(np.int64), cols.astype(np.int64)
        pairs.append((rows, cols))
        slices.append(np.full(len(rows), s, dtype=np.int64))
        preds.append(rows)
        gts.append(cols_valid[cols])
    if not pairs:
        return BatchedMatches(tuple(empty for _ in lead), empty, empty, pairs)
    flat = np.concatenate(slices)
    index = np.unravel_index(flat, lead) if lead else ()
    return BatchedMatches(tuple(i.astype(np.int64) for i in index), np.concatenate(preds), np.concatenate(gts), pairs)


@torch.no_grad()
def detection_cost(logits, box_code, gt_labels, gt_code, cls_weight=2.0, box_weight=0.25, alpha=0.25, gamma=2.0):
    """logits (...,Q,C), box_code (...,Q,10); gt_labels (...,G), gt_code (...,G,10), leading dims
    broadcast -> cost (...,Q,G), the formula of ``match_detection`` (padding columns: garbage)."""
    lead = torch.broadcast_shapes(logits.shape[:-2], gt_labels.shape[:-1])
    gt8 = gt_code[..., :8].expand(*lead, *gt_code.shape[-2:-1], 8)
    l1 = torch.cdist(box_code[..., :8].expand(*lead, *box_code.shape[-2:-1], 8), gt8, p=1)
    return cls_weight * focal_cost(logits, gt_labels, alpha, gamma) + box_weight * l1


@torch.no_grad()
def map_cost(logits, points, gt_labels, gt_orders, gt_valid, cls_weight=2.0, pts_weight=1.0, alpha=0.25, gamma=2.0):
    """logits (...,M,3), points (...,M,P,2); gt_labels (...,G), gt_orders (...,G,O,P,2), gt_valid
    (...,G,O), leading dims broadcast -> (cost (...,M,G), best order (...,M,G)), as ``match_map``."""
    pts_cost, best = ordered_points_cost(points, gt_orders, gt_valid)
    return cls_weight * focal_cost(logits, gt_labels, alpha, gamma) + pts_weight * pts_cost, best


def order_indices(p: int, closed: bool, both_directions: bool = False) -> torch.Tensor:
    """Point index tables (O,P) of the equivalent orders of a P-point polyline.

    Open: the two directions (O = 2). Closed (first == last point): every cyclic shift of the
    P-1 distinct points, closed again, in the stored direction only (O = P-1, VAD's
    ``shift_fixed_num_sampled_points_v2``); ``both_directions`` adds the reversed ring's shifts
    (O = 2(P-1), MapTR v0's polygon rule, our former default). Row 0 is the identity; row s of a
    ring is its roll by s to the right (point i takes point (i - s) mod (P-1)).
    """
    base = torch.arange(p)
    if not closed:
        return torch.stack([base, base.flip(0)])
    n = p - 1
    ring = (torch.arange(n)[None, :] - torch.arange(n)[:, None]) % n  # (n shifts, n points)
    if both_directions:
        ring = torch.cat([ring, ring.flip(1)])
    return torch.cat([ring, ring[:, :1]], 1)


def is_closed(polylines: torch.Tensor, closed_tol: float = CLOSED_TOL_M) -> torch.Tensor:
    """(…,P,2) -> (…,) bool: first and last point within ``closed_tol`` metres."""
    return torch.linalg.norm(polylines[..., 0, :] - polylines[..., -1, :], dim=-1) <= closed_tol


def polyline_orders(points: np.ndarray | torch.Tensor, closed_tol: float = CLOSED_TOL_M, both_directions: bool = False) -> torch.Tensor:
    """Equivalent point orders of one GT polyline (P,2) -> (O,P,2) (see ``order_indices``)."""
    pts = torch.as_tensor(points)
    return pts[order_indices(pts.shape[0], bool(is_closed(pts, closed_tol)), both_directions)]


def padded_orders(polylines: torch.Tensor, closed_tol: float = CLOSED_TOL_M, both_directions: bool = False,
                  closed: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """polylines (G,P,2) -> orders (G,O,P,2), valid (G,O) bool. O = P-1 (19 for P = 20, as VAD's
    v2 targets; 2(P-1) with ``both_directions``) when any polyline is closed, else 2; an open
    polyline's extra slots repeat its first order and are marked invalid (VAD pads them with
    -10000, which no prediction can match).

    VAD's v2 shifts a polygon's *original* vertices and resamples each shifted ring (a random 19
    of the shifts when it has more than 19 vertices); our sample contract keeps only the 20
    evenly resampled points, whose 19 shifts are the even resamplings starting at each of them.
    ``closed`` (G,) bool overrides the test (e.g. to treat a batch's all-zero padding as open).
    """
    g, p = polylines.shape[:2]
    closed = is_closed(polylines, closed_tol) if closed is None else closed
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
    """pred (...,M,P,2), gt_orders (...,G,O,P,2), gt_valid (...,G,O), leading dims broadcast ->
    cost (...,M,G) = min over valid orders of the summed L1 (inf where none is valid), and the best
    order index (...,M,G)."""
    m, p = pred_points.shape[-3:-1]
    g, o = gt_orders.shape[-4:-2]
    lead = torch.broadcast_shapes(pred_points.shape[:-3], gt_orders.shape[:-4], gt_valid.shape[:-2])
    # cdist only the valid (element, order) pairs, packed first per slice (an open polyline among
    # polygons has 2 of O): each pair's value is cdist's own, so the costs are unchanged
    valid = gt_valid.expand(*lead, g, o).reshape(*lead, g * o)
    slot = torch.sort((~valid).to(torch.uint8), dim=-1, stable=True).indices  # valid slots first, in order
    k = int(valid.sum(-1).max()) if valid.numel() else 0
    slot, packed_ok = slot[..., :k], valid.gather(-1, slot[..., :k])
    x2 = gt_orders.reshape(*gt_orders.shape[:-4], g * o, 2 * p).expand(*lead, g * o, 2 * p)
    x2 = x2.gather(-2, slot[..., None].expand(*lead, k, 2 * p))
    x1 = pred_points.reshape(*pred_points.shape[:-3], m, 2 * p).expand(*lead, m, 2 * p)
    packed = torch.cdist(x1, x2, p=1).masked_fill(~packed_ok.unsqueeze(-2), float("inf"))  # (...,M,k)
    dist = packed.new_full((*lead, m, g * o), float("inf"))
    dist.scatter_(-1, slot.unsqueeze(-2).expand(*lead, m, k), packed)
    cost, best = dist.view(*lead, m, g, o).min(-1)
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


# ---------------------------------------------------------------- a batch's map targets
class MapTargets(NamedTuple):
    """A batch's map GT, padded: labels (B,G) (-1 padding), orders (B,G,O,P,2) normalised, valid
    (B,G,O) (``padded_orders`` over the whole batch), mask (B,G) the real elements."""

    labels: torch.Tensor
    orders: torch.Tensor
    valid: torch.Tensor
    mask: torch.Tensor


def batched_map_targets(targets: Targets, both_directions: bool = False) -> MapTargets:
    """``losses.map_targets`` for the whole batch at once: O = P-1 (or 2(P-1)) when any real
    element of the batch is closed, else 2; a real element's valid orders are those
    ``map_targets`` gives it, padding elements have none."""
    b, g = targets.map_mask.shape
    flat = targets.map_polylines.flatten(0, 1)
    mask = targets.map_mask.flatten()
    closed = is_closed(flat) & mask  # all-zero padding would read as closed
    # normalising the points before the order gather is the same per value, on O times fewer points
    orders, valid = padded_orders(normalize_xy(flat), both_directions=both_directions, closed=closed)
    return MapTargets(targets.map_labels, orders.view(b, g, *orders.shape[1:]), (valid & mask[:, None]).view(b, g, -1), targets.map_mask)


def stack_map_targets(gts) -> MapTargets:
    """``losses.map_targets``' per-sample list -> ``MapTargets`` (orders and elements padded, invalid)."""
    b = len(gts)
    g = max([len(lab) for lab, _, _ in gts] + [1])
    o = max(orders.shape[1] for _, orders, _ in gts)
    ref = gts[0][1]
    labels = torch.full((b, g), -1, dtype=torch.long, device=ref.device)
    orders = ref.new_zeros((b, g, o, *ref.shape[2:]))
    valid = torch.zeros(b, g, o, dtype=torch.bool, device=ref.device)
    mask = torch.zeros(b, g, dtype=torch.bool, device=ref.device)
    for i, (lab, ords, val) in enumerate(gts):
        n, oi = ords.shape[:2]
        labels[i, :n], orders[i, :n, :oi], valid[i, :n, :oi], mask[i, :n] = lab, ords, val, True
    return MapTargets(labels, orders, valid, mask)
