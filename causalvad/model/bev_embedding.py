"""What both BEV encoders share: the BEV grid, its learned position encoding, the CAN-bus MLP, and
the ego-motion warp of the previous BEV into the current ego frame (``align_previous_bev``).

Grid convention (causalvad.geometry): row i at y = Y_MIN + (i + 0.5) * 60 m / H (row 0 rearmost),
column j at x = X_MIN + (j + 0.5) * 30 m / W. BEV tensors are (B,D,H,W) or flattened (B,H*W,D)
in row-major order (index i*W + j).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.geometry import X_MAX, X_MIN, Y_MAX, Y_MIN


def bev_grid_xy(h: int, w: int, device=None) -> torch.Tensor:
    """Cell centres (H*W,2) in metres, ego frame (x right, y forward), row-major."""
    ys = Y_MIN + (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * (Y_MAX - Y_MIN) / h
    xs = X_MIN + (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * (X_MAX - X_MIN) / w
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], -1).reshape(h * w, 2)


def bev_grid_normalized(h: int, w: int, device=None) -> torch.Tensor:
    """Cell centres (H*W,2) in [0,1] (x along columns, y along rows)."""
    v = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h
    u = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w
    gv, gu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([gu, gv], -1).reshape(h * w, 2)


class LearnedPositionalEncoding(nn.Module):
    """BEVFormer's learned encoding: a row embedding (D/2) and a column embedding (D/2), concatenated.
    Returns (H*W, D) (128 + 128 for D = 256)."""

    def __init__(self, dim: int, h: int, w: int):
        super().__init__()
        self.h, self.w = h, w
        self.row = nn.Embedding(h, dim // 2)
        self.col = nn.Embedding(w, dim - dim // 2)

    def forward(self) -> torch.Tensor:
        rows = self.row.weight[:, None, :].expand(self.h, self.w, -1)
        cols = self.col.weight[None, :, :].expand(self.h, self.w, -1)
        return torch.cat([cols, rows], -1).reshape(self.h * self.w, -1)


class CanBusMLP(nn.Module):
    """VAD/BEVFormer: can_bus (B,18) -> Linear(18, D/2) -> ReLU -> Linear(D/2, D) -> ReLU -> LayerNorm(D) -> (B,D).
    Added to every BEV query: this is where ego status enters VAD-tiny's features."""

    def __init__(self, dim: int, in_dim: int = 18):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, dim // 2), nn.ReLU(inplace=True), nn.Linear(dim // 2, dim), nn.ReLU(inplace=True), nn.LayerNorm(dim))

    def forward(self, can_bus: torch.Tensor) -> torch.Tensor:
        return self.net(can_bus)


def align_previous_bev(prev_bev: torch.Tensor, can_bus: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Warp the previous frame's BEV (B,H*W,D) into the current ego frame (B,H*W,D).

    A current cell centre (x, y) lies at global g = p + x*right(yaw) + y*forward(yaw); in the
    previous ego frame (p - delta, yaw - dyaw) it is at d = delta + x*right + y*forward
    projected on right/forward of the old yaw. right(a) = (sin a, -cos a), forward(a) = (cos a, sin a).
    """
    b, n, d = prev_bev.shape
    delta = can_bus[:, 0:2]
    yaw = can_bus[:, 16]
    yaw_prev = yaw - can_bus[:, 17] * (math.pi / 180.0)
    xy = bev_grid_xy(h, w, prev_bev.device)  # (HW,2)
    right = torch.stack([yaw.sin(), -yaw.cos()], -1)  # (B,2)
    fwd = torch.stack([yaw.cos(), yaw.sin()], -1)
    g = delta[:, None, :] + xy[None, :, 0:1] * right[:, None, :] + xy[None, :, 1:2] * fwd[:, None, :]  # (B,HW,2)
    right_p = torch.stack([yaw_prev.sin(), -yaw_prev.cos()], -1)
    fwd_p = torch.stack([yaw_prev.cos(), yaw_prev.sin()], -1)
    x_prev = (g * right_p[:, None, :]).sum(-1)
    y_prev = (g * fwd_p[:, None, :]).sum(-1)
    u = (x_prev - X_MIN) / (X_MAX - X_MIN)
    v = (y_prev - Y_MIN) / (Y_MAX - Y_MIN)
    grid = torch.stack([u, v], -1).view(b, h, w, 2) * 2.0 - 1.0
    prev_map = prev_bev.transpose(1, 2).reshape(b, d, h, w)
    out = F.grid_sample(prev_map, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.flatten(2).transpose(1, 2)
