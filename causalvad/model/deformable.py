"""Single-level deformable attention (Deformable DETR) written with ``grid_sample``.

A query predicts, per head, ``points`` sampling offsets around each of its ``anchors``
reference points and one attention weight per sample (softmax over anchors x points). Values
are read by bilinear interpolation; samples outside the map read zeros. Locations are
normalised [0,1]: x along the width (columns), y along the height (rows), so a BEV map whose
rows run along +y of the ego frame takes ``causalvad.geometry.normalize_xy`` coordinates directly.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def sample_values(value: torch.Tensor, locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear sampling.

    value (B,heads,Dh,H,W); locations (B,Nq,heads,S,2) in [0,1] (x, y); weights (B,Nq,heads,S).
    Returns (B,Nq,heads*Dh).
    """
    b, heads, dh, h, w = value.shape
    nq, s = locations.shape[1], locations.shape[3]
    grid = (2.0 * locations - 1.0).permute(0, 2, 1, 3, 4).reshape(b * heads, nq, s, 2)
    sampled = F.grid_sample(value.reshape(b * heads, dh, h, w), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    wts = weights.permute(0, 2, 1, 3).reshape(b * heads, 1, nq, s)
    out = (sampled * wts).sum(-1)  # (B*heads, Dh, Nq)
    return out.view(b, heads * dh, nq).transpose(1, 2)


def project_channels(linear: nn.Linear, feature_map: torch.Tensor) -> torch.Tensor:
    """``linear``'s weight (no bias) applied to every cell of ``feature_map`` (B,C,H,W) -> (B,C_out,H*W),
    channels first.

    Equal to ``linear(feature_map.flatten(2).transpose(1, 2)).transpose(1, 2)`` less the bias, but as
    one batched matmul W (C_out,C) @ X (B,C,HW) it needs no transposed copy in or out: the result
    views as (B,heads,Dh,H,W) for ``sample_values`` directly. The bias is added after sampling
    (``in_map_mass``), one pass over the projected map fewer.
    """
    x = feature_map.flatten(2)
    return torch.bmm(linear.weight.expand(x.shape[0], -1, -1), x)


def in_map_mass(locations: torch.Tensor, weights: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """locations (B,Nq,heads,S,2) in [0,1], weights (B,Nq,heads,S) -> (B,Nq,heads): the weighted
    sum of each sample's bilinear weight on cells inside the H x W map (1 for a sample well inside,
    0 wholly outside). A constant c added to every cell reads back as c times this mass (zero
    padding reads 0 outside), so a projection's bias can be added after sampling instead of to
    every cell of the map."""
    b, nq, heads, s, _ = locations.shape
    ones = locations.new_ones(1, 1, h, w).expand(b * heads, 1, h, w)
    return sample_values(ones.view(b, heads, 1, h, w), locations, weights)


def _add_bias(sampled: torch.Tensor, bias: torch.Tensor | None, mass: torch.Tensor) -> torch.Tensor:
    """sampled (B,Nq,heads*Dh) + bias (heads*Dh,) x mass (B,Nq,heads) per head."""
    if bias is None:
        return sampled
    b, nq, heads = mass.shape
    return (sampled.view(b, nq, heads, -1) + bias.view(heads, -1) * mass[..., None]).view(b, nq, -1)


def project_then_sample(linear: nn.Linear, feature_map: torch.Tensor, locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``sample_values`` of ``linear`` applied to every cell: feature_map (B,C,H,W); locations
    (B,Nq,heads,S,2) in [0,1]; weights (B,Nq,heads,S) -> (B,Nq,C_out). The bias joins after
    sampling (``in_map_mass``): one pass over the projected map fewer, forward and backward."""
    b, c, h, w = feature_map.shape
    heads = locations.shape[2]
    v = project_channels(linear, feature_map).view(b, heads, -1, h, w)
    return _add_bias(sample_values(v, locations, weights), linear.bias, in_map_mass(locations, weights, h, w))


def sample_then_project(linear: nn.Linear, feature_map: torch.Tensor, locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``project_then_sample`` computed in the other order (same shapes).

    Bilinear sampling and the weighted sum are linear, so each head's projection W_h (C_out/heads, C)
    can act after them on the C-channel mixture: W_h sum_s w_s x(l_s) + b_h mass. It samples C
    channels per head instead of C/heads, but never projects the whole map: cheaper when
    heads*Nq*S < H*W (detection: 800 samples against 2,500 cells on nano).
    """
    b, nq, heads, s, _ = locations.shape
    c, h, w = feature_map.shape[1:]
    grid = (2.0 * locations - 1.0).permute(0, 2, 1, 3, 4).reshape(b, heads * nq, s, 2)
    wts = weights.permute(0, 2, 1, 3).reshape(b, 1, heads * nq, s)
    sampled = F.grid_sample(feature_map, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    mixed = (sampled * wts).sum(-1).view(b, c, heads, nq)  # (B,C,heads,Nq)
    out = torch.einsum("hjc,bchn->bnhj", linear.weight.view(heads, -1, c), mixed).reshape(b, nq, -1)  # (B,Nq,C_out)
    return _add_bias(out, linear.bias, in_map_mass(locations, weights, h, w))


def init_offset_bias(bias: torch.Tensor, heads: int, anchors: int, points: int) -> None:
    """Deformable DETR's start: head h looks along direction 2*pi*h/heads, point k at distance k+1 (cells)."""
    theta = torch.arange(heads, dtype=torch.float32) * (2.0 * math.pi / heads)
    grid = torch.stack([theta.cos(), theta.sin()], -1)
    grid = grid / grid.abs().max(-1, keepdim=True)[0]
    grid = grid.view(heads, 1, 1, 2).repeat(1, anchors, points, 1)
    grid = grid * torch.arange(1, points + 1, dtype=torch.float32).view(1, 1, points, 1)
    with torch.no_grad():
        bias.copy_(grid.flatten())


class DeformableAttention(nn.Module):
    """query (B,Nq,D) (+ query_pos), reference (B,Nq,A,2) in [0,1], value (B,D,H,W) -> (B,Nq,D).

    Offsets are in feature cells (divided by (W,H) before being added to the reference).
    ``value_proj`` and ``output_proj`` are the usual linear maps; no residual here.
    """

    def __init__(self, dim: int, heads: int, points: int, anchors: int = 1):
        super().__init__()
        self.dim, self.heads, self.points, self.anchors = dim, heads, points, anchors
        self.offsets = nn.Linear(dim, heads * anchors * points * 2)
        self.weights = nn.Linear(dim, heads * anchors * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.offsets.weight)
        init_offset_bias(self.offsets.bias, heads, anchors, points)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def locations(self, query: torch.Tensor, reference: torch.Tensor, h: int, w: int) -> torch.Tensor:
        """Sampling locations (B,Nq,heads,A*P,2) in [0,1]."""
        b, nq, _ = query.shape
        off = self.offsets(query).view(b, nq, self.heads, self.anchors, self.points, 2)
        scale = query.new_tensor([w, h])
        loc = reference[:, :, None, :, None, :] + off / scale
        return loc.reshape(b, nq, self.heads, self.anchors * self.points, 2)

    def forward(self, query: torch.Tensor, reference: torch.Tensor, value: torch.Tensor, query_pos: torch.Tensor | None = None) -> torch.Tensor:
        q = query if query_pos is None else query + query_pos
        b, nq, _ = q.shape
        h, w = value.shape[-2:]
        loc = self.locations(q, reference, h, w)
        wts = self.weights(q).view(b, nq, self.heads, -1).softmax(-1)
        if self.heads * nq * loc.shape[3] < h * w:  # fewer samples than cells: project the samples
            return self.output_proj(sample_then_project(self.value_proj, value, loc, wts))
        return self.output_proj(project_then_sample(self.value_proj, value, loc, wts))


class FFN(nn.Module):
    """Linear -> ReLU -> dropout -> Linear -> dropout, with the residual added (post-norm is the caller's)."""

    def __init__(self, dim: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(hidden, dim), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))
