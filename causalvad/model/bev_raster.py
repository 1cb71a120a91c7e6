"""Raster BEV encoder (nano default): a CNN over the world's BEV raster -> BEV (B,H*W,D).

The raster (B,C,100,100) lies on the geometry grid (row 0 rearmost, column 0 leftmost), as the
BEV queries do, so the CNN keeps the layout: k = floor(log2(min(raster_h / bev_h, raster_w /
bev_w))) stride-2 steps, the first one in the very first 3x3 conv block (a full-resolution
block doubled the CPU cost for no gain on the nano world), a second 3x3 block, the remaining
stride-2 blocks, an adaptive average pool to exactly (bev_h, bev_w), then a 3x3 block and a 1x1
projection to D. The learned position
encoding and (unless ego_status is "none") the CAN-bus MLP are added, as in the camera encoder.

Temporal fusion (``ModelConfig.raster_temporal``, off by default): the previous frame's BEV
(B,H*W,D) is warped into the current ego frame by the ego motion in ``can_bus`` (the camera
encoder's warp, ``bev_embedding.align_previous_bev``: [0:2] translation since the previous key
frame, global frame, m; [16] yaw, rad; [17] yaw change, degrees; bilinear ``grid_sample``, zeros
where the old grid does not cover), concatenated with the current BEV and mixed by a 1x1 conv
(2D -> D, zero-initialised, so a fresh model starts as the single-frame one) whose output is
added to the current BEV before the final LayerNorm. With ``prev_bev=None``, or for the samples
whose ``scene_start`` is True, the output is exactly the single-frame BEV (a ``torch.where``,
not a multiplication by 0). The warp is geometry only, applied whatever ``ego_status`` says (as
the camera encoder's). Without ``raster_temporal``, ``prev_bev`` is accepted and ignored.
Training feeds the previous BEV through VAD's queue (engine/temporal_queue.py), inference frame
by frame (engine/inference.py, sim/planners.py): ``VAD.temporal`` is True with this option.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.model.bev_embedding import CanBusMLP, LearnedPositionalEncoding, align_previous_bev

RASTER_HW = (100, 100)  # the world's raster size (causalvad.world), checked at run time


def conv_block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class RasterBEVEncoder(nn.Module):
    def __init__(self, cfg, raster_hw: tuple[int, int] = RASTER_HW):
        super().__init__()
        self.cfg = cfg
        c, d, h, w = cfg.raster_width, cfg.embed_dim, cfg.bev_h, cfg.bev_w
        downs = max(0, int(math.floor(math.log2(max(1.0, min(raster_hw[0] / h, raster_hw[1] / w))))))
        layers = [conv_block(cfg.raster_channels, c, stride=2 if downs else 1), conv_block(c, c)]
        for _ in range(downs - 1):
            layers.append(conv_block(c, c, stride=2))
        self.body = nn.Sequential(*layers)
        self.head = nn.Sequential(conv_block(c, c), nn.Conv2d(c, d, 1))
        self.pos = LearnedPositionalEncoding(d, h, w)
        self.can_bus_mlp = CanBusMLP(d, cfg.can_bus_dim) if cfg.ego_status != "none" else None
        self.norm = nn.LayerNorm(d)
        self.fuse = nn.Conv2d(2 * d, d, 1) if getattr(cfg, "raster_temporal", False) else None
        if self.fuse is not None:
            nn.init.zeros_(self.fuse.weight)
            nn.init.zeros_(self.fuse.bias)

    def forward(self, raster: torch.Tensor, can_bus: torch.Tensor, prev_bev: torch.Tensor | None = None,
                scene_start: torch.Tensor | None = None) -> torch.Tensor:
        """raster (B,C,H,W) float; can_bus (B,18); prev_bev (B,bev_h*bev_w,D) or None; scene_start
        (B,) bool or None (all False): where True, prev_bev is not used -> (B,bev_h*bev_w,D)."""
        h, w = self.cfg.bev_h, self.cfg.bev_w
        x = self.body(raster)
        if x.shape[-2:] != (h, w):
            x = F.adaptive_avg_pool2d(x, (h, w))
        # the head's 1x1 conv as a linear map over the cells: the (B,HW,D) layout comes out directly,
        # and torch's CPU 1x1 conv took its slow path here (8.5 ms of a nano step, forward + backward)
        hidden = self.head[0](x).flatten(2).transpose(1, 2)  # (B,HW,c)
        proj = self.head[1]
        bev = F.linear(hidden, proj.weight.flatten(1), proj.bias)  # (B,HW,D)
        bev = bev + self.pos()[None]
        if self.can_bus_mlp is not None:
            bev = bev + self.can_bus_mlp(can_bus)[:, None, :]
        if self.fuse is not None and prev_bev is not None:
            b, n, d = bev.shape
            aligned = align_previous_bev(prev_bev, can_bus, h, w)
            both = torch.cat([bev, aligned], -1).transpose(1, 2).reshape(b, 2 * d, h, w)
            fused = bev + self.fuse(both).flatten(2).transpose(1, 2)
            bev = fused if scene_start is None else torch.where(scene_start.view(b, 1, 1), bev, fused)
        return self.norm(bev)
