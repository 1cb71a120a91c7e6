"""Hungarian matching (scipy) for detection and map, and the map's order-invariant targets.

Detection cost (VAD / BEVFormer ``HungarianAssigner3D``): ``cls_w * focal_cost + box_w * L1`` where
the L1 runs over the first 8 dims of the box code (cx, cy, log w, log l, cz, log h, sin, cos).
Map cost (VAD ``MapHungarianAssigner3D``): ``cls_w * focal_cost + pts_w * min over GT orders of
the L1 distance between the flattened normalised points`` (summed over the P x 2 values); the
order achieving the minimum is the one the point losses use. The GT orders follow VAD-tiny's
``map_gt_shift_pts_pattern='v2'``: an open polyline in its two directions, a polygon in its
P-1 cyclic shifts, one direction (``padded_orders``).

Focal cost (mmdet ``FocalLossCost``), p = sigmoid(logit) of the GT class:
  pos = -log(p + eps) * alpha * (1 - p)^gamma, neg = -log(1 - p + eps) * (1 - alpha) * p^gamma,
  cost = pos - neg.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

EPS = 1e-12
CLOSED_TOL_M = 1e-3  # a polyline whose first and last points are this close (metres) is a polygon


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
