"""BEVFormer-style camera BEV encoder (VAD-tiny's): images -> BEV features (B,H*W,D).

Per layer (post-norm, as BEVFormer): temporal self-attention -> norm -> spatial cross-attention
-> norm -> FFN -> norm.

* BEV queries: a learned (H*W,D) embedding, plus the CAN-bus MLP of can_bus (B,18) when
  ``ego_status`` is not "none", with the learned row/column position encoding as query_pos.
* Spatial cross-attention: every BEV cell is a pillar of 4 points at z = pillar_heights
  (metres); each point is projected into each camera (ego -> camera by inverse(cam2ego), then
  the intrinsics). A camera is sampled by a cell only if at least one of its pillar points
  lands in front of the camera and inside the image ("the cameras a pillar projects into");
  the result is averaged over those cameras. Each head samples ``sca_points`` points split
  evenly over the 4 projected anchors.
* Temporal self-attention: deformable attention over two BEV "queues", [previous BEV aligned
  to the current ego frame, current queries], averaged. The previous BEV (B,H*W,D) is warped by
  the ego motion read from can_bus ([0:2] translation since the previous key frame, global
  frame, m; [16] current yaw, rad; [17] yaw change, degrees) with bilinear grid_sample (zeros
  where the old grid does not cover). With no previous BEV, or where ``scene_start`` is True,
  both queues are the current queries (BEVFormer's scene start). This warp is geometry only:
  it is applied whatever ``ego_status`` says.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.model.bev_embedding import (
    CanBusMLP,
    LearnedPositionalEncoding,
    align_previous_bev,
    bev_grid_normalized,
    bev_grid_xy,
)
from causalvad.model.deformable import FFN, init_offset_bias, sample_values

DEPTH_EPS = 1e-5  # metres: a point must lie this far in front of the camera (BEVFormer's eps)


def preprocess_images(images: torch.Tensor, intrinsics: torch.Tensor, size: tuple[int, int], mean, std, bgr: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 (B,N,3,H,W) RGB -> normalised float (B*N,3,h,w) at ``size`` = (h, w), and intrinsics
    (B,N,3,3) scaled to that size (fx, cx by w/W; fy, cy by h/H). ``bgr`` reverses the channels
    before ``(x - mean) / std`` (mean, std given in the order the network sees)."""
    b, n, c, h0, w0 = images.shape
    x = images.reshape(b * n, c, h0, w0).float()
    h, w = size
    if (h0, w0) != (h, w):
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)
        scale = intrinsics.new_tensor([w / w0, h / h0, 1.0]).view(1, 1, 3, 1)
        intrinsics = intrinsics * scale
    if bgr:
        x = x.flip(1)
    mean_t = x.new_tensor(mean).view(1, 3, 1, 1)
    std_t = x.new_tensor(std).view(1, 3, 1, 1)
    return (x - mean_t) / std_t, intrinsics


def project_pillars(points: torch.Tensor, intrinsics: torch.Tensor, cam2ego: torch.Tensor, image_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Project pillar points into every camera.

    points (Nq,A,3) ego frame, metres; intrinsics (B,N,3,3) pixels for an image of ``image_hw``;
    cam2ego (B,N,4,4) (camera frame x right, y down, z forward).
    Returns reference (B,N,Nq,A,2): pixel (u/W, v/H) in [0,1] where visible, and hit (B,N,Nq,A)
    bool: in front of the camera (depth > DEPTH_EPS) and inside the image.
    """
    h, w = image_hw
    ego2cam = torch.linalg.inv(cam2ego.double()).float()  # (B,N,4,4)
    homo = torch.cat([points, points.new_ones(*points.shape[:-1], 1)], -1)  # (Nq,A,4)
    cam = torch.einsum("bnij,qaj->bnqai", ego2cam, homo)[..., :3]  # (B,N,Nq,A,3)
    pix = torch.einsum("bnij,bnqaj->bnqai", intrinsics, cam)
    depth = pix[..., 2]
    in_front = depth > DEPTH_EPS
    uv = pix[..., :2] / depth.clamp(min=DEPTH_EPS).unsqueeze(-1)
    ref = uv / uv.new_tensor([w, h])
    inside = (ref[..., 0] > 0) & (ref[..., 0] < 1) & (ref[..., 1] > 0) & (ref[..., 1] < 1)
    hit = in_front & inside
    return torch.where(hit.unsqueeze(-1), ref, torch.full_like(ref, -2.0)), hit


class TemporalSelfAttention(nn.Module):
    """query (B,HW,D), query_pos (HW,D), prev (B,HW,D) aligned -> (B,HW,D) (without residual).
    Offsets and weights come from [prev, query + pos] (2D); each of the 2 queues has its own."""

    queues = 2

    def __init__(self, dim: int, heads: int, points: int, h: int, w: int):
        super().__init__()
        self.dim, self.heads, self.points, self.h, self.w = dim, heads, points, h, w
        self.offsets = nn.Linear(2 * dim, self.queues * heads * points * 2)
        self.weights = nn.Linear(2 * dim, self.queues * heads * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.offsets.weight)
        init_offset_bias(self.offsets.bias, heads, self.queues, points)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        b, n, d = query.shape
        q = query + query_pos
        mix = torch.cat([prev, q], -1)
        off = self.offsets(mix).view(b, n, self.heads, self.queues, self.points, 2)
        wts = self.weights(mix).view(b, n, self.heads, self.queues, self.points).softmax(-1)
        ref = bev_grid_normalized(self.h, self.w, query.device)  # (HW,2)
        loc = ref[None, :, None, None, None, :] + off / query.new_tensor([self.w, self.h])
        out = 0
        for k, v_in in enumerate((prev, query)):
            v = self.value_proj(v_in).transpose(1, 2).reshape(b, self.heads, d // self.heads, self.h, self.w)
            out = out + sample_values(v, loc[:, :, :, k], wts[:, :, :, k])
        return self.output_proj(out / self.queues)


class SpatialCrossAttention(nn.Module):
    """BEV queries (B,HW,D) + pos read the camera features (B,N,D,h,w) at their pillars' projections.

    reference (B,N,HW,A,2), hit (B,N,HW,A) from ``project_pillars``. A query's result is the mean
    over the cameras it hits (zero where it hits none). Returns (B,HW,D) (without residual).
    """

    def __init__(self, dim: int, heads: int, points: int, anchors: int):
        super().__init__()
        self.dim, self.heads, self.anchors = dim, heads, anchors
        self.points = points // anchors
        self.offsets = nn.Linear(dim, heads * anchors * self.points * 2)
        self.weights = nn.Linear(dim, heads * anchors * self.points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.offsets.weight)
        init_offset_bias(self.offsets.bias, heads, anchors, self.points)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def forward(self, query, query_pos, features, reference, hit):
        b, n_cam, d, fh, fw = features.shape
        nq = query.shape[1]
        q = query + query_pos
        off = self.offsets(q).view(b, 1, nq, self.heads, self.anchors, self.points, 2) / q.new_tensor([fw, fh])
        wts = self.weights(q).view(b, 1, nq, self.heads, self.anchors * self.points).softmax(-1)
        loc = reference[:, :, :, None, :, None, :] + off  # (B,N,Nq,heads,A,P,2)
        loc = loc.reshape(b * n_cam, nq, self.heads, self.anchors * self.points, 2)
        wts = wts.expand(b, n_cam, -1, -1, -1).reshape(b * n_cam, nq, self.heads, -1)
        v = self.value_proj(features.flatten(3).transpose(2, 3))  # (B,N,hw,D)
        v = v.transpose(2, 3).reshape(b * n_cam, self.heads, d // self.heads, fh, fw)
        cam_hit = hit.any(-1)  # (B,N,Nq)
        # BEVFormer's rebatching: each camera samples only the queries whose pillar it hits (about a
        # sixth of them each on six cameras), padded to the most any camera has; the others would be
        # multiplied by zero below, so the result is the same as sampling every query on every camera
        counts = cam_hit.flatten(0, 1).sum(1)  # (B*N,)
        width = max(1, int(counts.max()))
        order = torch.argsort((~cam_hit).flatten(0, 1).to(torch.int8), dim=1, stable=True)[:, :width]  # hit queries first
        valid = (torch.arange(width, device=order.device)[None] < counts[:, None]).to(wts.dtype)  # (B*N,L)
        s = loc.shape[3]
        loc = loc.gather(1, order[:, :, None, None, None].expand(-1, -1, self.heads, s, 2))
        wts = wts.gather(1, order[:, :, None, None].expand(-1, -1, self.heads, s)) * valid[:, :, None, None]
        sampled = sample_values(v, loc, wts)  # (B*N,L,D), padding rows zero
        rows = (order + (torch.arange(b * n_cam, device=order.device) // n_cam * nq)[:, None]).flatten()
        summed = sampled.new_zeros(b * nq, d).index_add(0, rows, sampled.reshape(-1, d)).view(b, nq, d)
        count = cam_hit.sum(1).clamp(min=1).unsqueeze(-1).to(summed.dtype)
        return self.output_proj(summed / count)


class BEVFormerLayer(nn.Module):
    def __init__(self, dim, ffn_dim, heads, tsa_points, sca_points, anchors, h, w, dropout):
        super().__init__()
        self.tsa = TemporalSelfAttention(dim, heads, tsa_points, h, w)
        self.sca = SpatialCrossAttention(dim, heads, sca_points, anchors)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)
        self.ffn = FFN(dim, ffn_dim, dropout)

    def forward(self, query, query_pos, prev, features, reference, hit):
        query = self.norm1(query + self.drop(self.tsa(query, query_pos, prev)))
        query = self.norm2(query + self.drop(self.sca(query, query_pos, features, reference, hit)))
        return self.norm3(self.ffn(query))


class CameraBEVEncoder(nn.Module):
    """Camera features -> BEV (B,H*W,D). The backbone and neck are VAD's own top-level stages;
    VAD runs them (``preprocess_images`` -> backbone -> neck) and passes the features here."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        d, h, w = cfg.embed_dim, cfg.bev_h, cfg.bev_w
        self.bev_embed = nn.Embedding(h * w, d)
        self.pos = LearnedPositionalEncoding(d, h, w)
        self.can_bus_mlp = CanBusMLP(d, cfg.can_bus_dim) if cfg.ego_status != "none" else None
        self.layers = nn.ModuleList(
            BEVFormerLayer(d, cfg.ffn_dim, cfg.num_heads, cfg.tsa_points, cfg.sca_points, len(cfg.pillar_heights), h, w, cfg.dropout)
            for _ in range(cfg.bev_layers)
        )
        self.register_buffer("pillar_z", torch.tensor(cfg.pillar_heights, dtype=torch.float32), persistent=False)

    def pillar_points(self, device) -> torch.Tensor:
        """(H*W,A,3) pillar points, metres."""
        xy = bev_grid_xy(self.cfg.bev_h, self.cfg.bev_w, device)
        a = self.pillar_z.numel()
        return torch.cat([xy[:, None, :].expand(-1, a, -1), self.pillar_z.view(1, a, 1).expand(xy.shape[0], -1, 1)], -1)

    def forward(self, features: torch.Tensor, intrinsics: torch.Tensor, inputs, prev_bev: torch.Tensor | None = None) -> torch.Tensor:
        """features (B,N,D,h,w) from the neck; intrinsics (B,N,3,3) for the resized images
        (cfg.image_h, cfg.image_w); inputs: cam2ego, can_bus, scene_start; prev_bev (B,H*W,D) or None."""
        cfg = self.cfg
        b = features.shape[0]
        reference, hit = project_pillars(self.pillar_points(features.device), intrinsics, inputs.cam2ego.float(), (cfg.image_h, cfg.image_w))
        query = self.bev_embed.weight[None].expand(b, -1, -1)
        if self.can_bus_mlp is not None:
            query = query + self.can_bus_mlp(inputs.can_bus)[:, None, :]
        pos = self.pos()[None]
        if prev_bev is None:
            prev = query
        else:
            aligned = align_previous_bev(prev_bev, inputs.can_bus, cfg.bev_h, cfg.bev_w)
            prev = torch.where(inputs.scene_start.view(b, 1, 1), query, aligned)
        for layer in self.layers:
            query = layer(query, pos, prev, features, reference, hit)
        return query
