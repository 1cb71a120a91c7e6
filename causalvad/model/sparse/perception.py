"""Sparse perception (SparseDrive's symmetric detection and map heads): instances refined layer by
layer by deformable feature aggregation, no dense BEV.

An instance is an anchor plus a feature (D). Detection anchors are box codes (B,Q,10): cx, cy
(m), log w, log l, cz, log h, sin, cos, vx, vy, the code VAD's losses regress, so the refined
anchor of each layer *is* that layer's box. Map anchors are polylines (B,M,P,2) normalised to
[0,1], refined in inverse-sigmoid space (as VAD's map decoder) and resampled to the contract's 20
points. Both start from learned anchors (SparseDrive: K-means of the train boxes and lines; here
learnable parameters spread over the range) with learned features.

One layer (post-norm): self-attention over the instances (anchor embeddings as positions) -> norm
-> deformable aggregation at the anchor's keypoints (+ residual) -> norm -> FFN -> norm -> class
and refinement heads. The refined anchor is detached before the next layer (VAD / Sparse4D).

Temporal instances (instance_bank.py): with a previous frame, after the first layer (before it
with a single layer) the instance set becomes [the Kd carried instances, ego-motion compensated,
with their features; the Q-Kd fresh instances ranked best by the first layer's scores]; samples
at a scene start keep the fresh set. Deviation from SparseDrive: no separate temporal
cross-attention from the current to the carried instances (the carried ones take part in the
self-attention instead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from causalvad.geometry import MAP_POINTS, X_MAX, X_MIN, Y_MAX, Y_MIN
from causalvad.model.decoder_layer import mlp_head
from causalvad.model.deformable import FFN, inverse_sigmoid
from causalvad.model.detection import CLS_BIAS_INIT
from causalvad.model.map_decoder import resample_points
from causalvad.model.sparse.deformable_aggregation import (
    FIXED_BOX_KEYPOINTS,
    DeformableFeatureAggregation,
    box_keypoints,
    polyline_keypoints,
)
from causalvad.model.sparse.instance_bank import gather_rows, topk_rows

CAR_SIZE_M = (1.9, 4.5, 1.6)  # w, l, h of the anchors' starting size


def encoder_mlp(in_dim: int, dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(inplace=True), nn.LayerNorm(dim), nn.Linear(dim, dim))


class BoxAnchorEncoder(nn.Module):
    """Box codes (B,N,10) -> anchor embeddings (B,N,D) (each part brought to unit scale first)."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = encoder_mlp(10, dim)

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        lo, hi = code.new_tensor([X_MIN, Y_MIN]), code.new_tensor([X_MAX, Y_MAX])
        xy = (code[..., 0:2] - lo) / (hi - lo)
        return self.mlp(torch.cat([xy, code[..., 2:4], code[..., 4:5] / 2.0, code[..., 5:8], code[..., 8:10] / 10.0], -1))


class PolylineAnchorEncoder(nn.Module):
    """Polylines (B,N,P,2) normalised -> (B,N,D)."""

    def __init__(self, points: int, dim: int):
        super().__init__()
        self.mlp = encoder_mlp(2 * points, dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.mlp(points.flatten(2))


class InstanceLayer(nn.Module):
    """instances (B,N,D), anchor embeddings (B,N,D), keypoint views (uv, visible), features -> (B,N,D)."""

    def __init__(self, dim, ffn_dim, heads, dropout, views, keypoints, learned_keypoints=0):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.dfa = DeformableFeatureAggregation(dim, heads, views, keypoints, learned_keypoints)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)
        self.ffn = FFN(dim, ffn_dim, dropout)

    def forward(self, x, pos, keypoints_fn, project, features):
        """``keypoints_fn(x + pos)`` -> keypoints (B,N,K,3) m; ``project`` keypoints -> (uv, visible)."""
        qk = x + pos
        x = self.norm1(x + self.drop(self.self_attn(qk, qk, x, need_weights=False)[0]))
        q = x + pos
        uv, visible = project(keypoints_fn(q))
        x = self.norm2(x + self.drop(self.dfa(q, uv, visible, features)))
        return self.norm3(self.ffn(x))


@dataclass
class InstanceOutputs:
    queries: torch.Tensor   # (L,B,N,D)
    logits: torch.Tensor    # (L,B,N,C) raw (before the logit site)
    anchors: torch.Tensor   # (L,B,N,10) boxes or (L,B,N,20,2) normalised points
    native: torch.Tensor    # the last layer's anchors as refined: (B,N,10) or (B,N,P,2) (what the bank carries)


def merge_carried(fresh: torch.Tensor, fresh_anchor: torch.Tensor, score: torch.Tensor, carried: torch.Tensor,
                  carried_anchor: torch.Tensor, has_prev: torch.Tensor):
    """[carried (B,K,D) and anchors; the N-K fresh rows best by ``score`` (B,N)] where ``has_prev``
    (B,), else the fresh set unchanged. Returns (features (B,N,D), anchors (B,N,...))."""
    n, k = fresh.shape[1], carried.shape[1]
    if k == 0:
        return fresh, fresh_anchor
    keep = topk_rows(score, n - k).sort(dim=1).values  # the fresh survivors stay in their learned order
    feat = torch.cat([carried, gather_rows(fresh, keep)], 1)
    anchor = torch.cat([carried_anchor, gather_rows(fresh_anchor, keep)], 1)
    sel = has_prev.view(-1, *([1] * (fresh.ndim - 1)))
    sel_a = has_prev.view(-1, *([1] * (fresh_anchor.ndim - 1)))
    return torch.where(sel, feat, fresh), torch.where(sel_a, anchor, fresh_anchor)


class SparseDetectionHead(nn.Module):
    def __init__(self, cfg, views: int):
        super().__init__()
        d, q, self.layers_n = cfg.embed_dim, cfg.num_object_queries, cfg.det_layers
        g = torch.Generator().manual_seed(0)  # a fixed spread of starting anchors, whatever the global seed
        anchor = torch.zeros(q, 10)
        anchor[:, 0] = X_MIN + (X_MAX - X_MIN) * torch.rand(q, generator=g)
        anchor[:, 1] = Y_MIN + (Y_MAX - Y_MIN) * torch.rand(q, generator=g)
        anchor[:, 2], anchor[:, 3], anchor[:, 5] = (math.log(s) for s in CAR_SIZE_M)
        anchor[:, 6] = 1.0  # sin: heading along +y, the world's driving direction
        self.anchor = nn.Parameter(anchor)
        self.feature = nn.Parameter(torch.zeros(q, d))
        self.anchor_embed = BoxAnchorEncoder(d)
        k_l = cfg.sparse.learned_keypoints
        self.layers = nn.ModuleList(InstanceLayer(d, cfg.ffn_dim, cfg.num_heads, cfg.dropout, views, FIXED_BOX_KEYPOINTS + k_l, k_l)
                                    for _ in range(cfg.det_layers))
        self.cls_branches = nn.ModuleList(mlp_head(d, cfg.num_classes) for _ in range(cfg.det_layers))
        self.reg_branches = nn.ModuleList(mlp_head(d, 10, norm=False) for _ in range(cfg.det_layers))
        for head in self.cls_branches:
            nn.init.constant_(head[-1].bias, CLS_BIAS_INIT)

    @staticmethod
    def refine(anchor: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Position, log sizes and velocity are residuals on the anchor; sin and cos are predicted outright."""
        return torch.cat([anchor[..., 0:6] + delta[..., 0:6], delta[..., 6:8], anchor[..., 8:10] + delta[..., 8:10]], -1)

    def forward(self, features, project, carried=None, has_prev=None) -> InstanceOutputs:
        """features (B,V,D,h,w); ``project`` keypoints (B,N,K,3) -> (uv, visible); carried (features
        (B,Kd,D), box codes (B,Kd,10) already in this frame) or None; has_prev (B,) bool."""
        b = features.shape[0]
        x = self.feature[None].expand(b, -1, -1)
        anchor = self.anchor[None].expand(b, -1, -1)
        merge_at = 1 if self.layers_n > 1 else 0
        qs, logits, boxes = [], [], []
        for i, (layer, cls_head, reg_head) in enumerate(zip(self.layers, self.cls_branches, self.reg_branches)):
            if carried is not None and i == merge_at:
                score = logits[-1].detach().sigmoid().max(-1)[0] if logits else -torch.arange(x.shape[1], device=x.device).float().expand(b, -1)
                x, anchor = merge_carried(x, anchor, score, carried[0], carried[1], has_prev)
            pos = self.anchor_embed(anchor)
            x = layer(x, pos, lambda q, a=anchor, lay=layer: box_keypoints(a, lay.dfa.learned_offsets(q)), project, features)
            box = self.refine(anchor, reg_head(x))
            qs.append(x)
            logits.append(cls_head(x))
            boxes.append(box)
            anchor = box.detach()
        return InstanceOutputs(torch.stack(qs), torch.stack(logits), torch.stack(boxes), boxes[-1])


class SparseMapHead(nn.Module):
    def __init__(self, cfg, views: int):
        super().__init__()
        d, m, self.p, self.layers_n = cfg.embed_dim, cfg.num_map_queries, cfg.map_points, cfg.map_layers
        g = torch.Generator().manual_seed(1)
        start = 0.15 + 0.7 * torch.rand(m, 1, 2, generator=g)
        angle = 2 * math.pi * torch.rand(m, 1, generator=g)
        direction = torch.stack([angle.cos(), angle.sin()], -1) * 0.3
        t = torch.linspace(0.0, 1.0, self.p).view(1, self.p, 1)
        self.anchor = nn.Parameter((start + t * direction).clamp(0.02, 0.98))  # (M,P,2) short straight lines
        self.feature = nn.Parameter(torch.zeros(m, d))
        self.anchor_embed = PolylineAnchorEncoder(self.p, d)
        self.layers = nn.ModuleList(InstanceLayer(d, cfg.ffn_dim, cfg.num_heads, cfg.dropout, views, self.p)
                                    for _ in range(cfg.map_layers))
        self.cls_branches = nn.ModuleList(mlp_head(d, cfg.num_map_classes) for _ in range(cfg.map_layers))
        self.reg_branches = nn.ModuleList(mlp_head(d, 2 * self.p, norm=False) for _ in range(cfg.map_layers))
        for head in self.cls_branches:
            nn.init.constant_(head[-1].bias, CLS_BIAS_INIT)

    def forward(self, features, project, carried=None, has_prev=None) -> InstanceOutputs:
        """As the detection head; carried = (features (B,Km,D), points (B,Km,P,2) normalised, this frame).
        ``anchors`` of the result: (L,B,M,20,2) normalised (resampled from the P refined points)."""
        b = features.shape[0]
        x = self.feature[None].expand(b, -1, -1)
        anchor = self.anchor[None].expand(b, -1, -1, -1)
        merge_at = 1 if self.layers_n > 1 else 0
        qs, logits, points = [], [], []
        for i, (layer, cls_head, reg_head) in enumerate(zip(self.layers, self.cls_branches, self.reg_branches)):
            if carried is not None and i == merge_at:
                score = logits[-1].detach().sigmoid().max(-1)[0] if logits else -torch.arange(x.shape[1], device=x.device).float().expand(b, -1)
                x, anchor = merge_carried(x, anchor, score, carried[0], carried[1].clamp(0.0, 1.0), has_prev)
            pos = self.anchor_embed(anchor)
            x = layer(x, pos, lambda q, a=anchor: polyline_keypoints(a), project, features)
            refined = (reg_head(x).view(b, -1, self.p, 2) + inverse_sigmoid(anchor)).sigmoid()
            qs.append(x)
            logits.append(cls_head(x))
            points.append(refined)
            anchor = refined.detach()
        stacked = torch.stack(points)  # (L,B,M,P,2)
        out = resample_points(stacked.flatten(0, 1), MAP_POINTS).view(*stacked.shape[:3], MAP_POINTS, 2)
        return InstanceOutputs(torch.stack(qs), torch.stack(logits), out, points[-1])
