"""Deformable feature aggregation (SparseDrive / Sparse4D) in plain PyTorch: an instance reads the
sensor features at keypoints of its anchor, with weights it predicts, instead of a dense BEV.

Keypoints (metres, ego frame, (B,N,K,3)):
  boxes      7 fixed ones (centre; front and rear face centres along the heading; left and right
             across it; top and bottom) plus ``learned`` ones: offsets predicted from the instance
             feature, tanh-bounded to the box (+-half its length, width, height), in the box frame;
  polylines  the anchor's P points at z = 0 (no learned ones, as SparseDrive's map head).
Views (``project``): camera presets project every keypoint into every camera with the batch's
calibration (inverse(cam2ego), then the intrinsics of the resized images, as bev_camera.py does;
(u/W, v/H) in [0,1]); a keypoint counts in a view if it lies in front of the camera and inside
the image. Raster presets have one view, the raster feature map, on the BEV grid: (x, y) ->
``normalize_xy`` (rows along +y, as deformable.py reads the BEV).
Aggregation: bilinear ``grid_sample`` of the value-projected features at every (view, keypoint);
per group of D/G channels, softmax weights over the visible (view, keypoint) pairs (none visible:
zero); the weighted sum goes through an output projection. The caller adds the residual.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.geometry import denormalize_xy, normalize_xy
from causalvad.model.bev_camera import DEPTH_EPS

FIXED_BOX_KEYPOINTS = 7
LOG_SIZE_CLAMP = (-3.0, 4.0)  # log metres: keeps exp() finite while anchors are still wild


def box_keypoints(code: torch.Tensor, learned: torch.Tensor | None = None) -> torch.Tensor:
    """code (B,N,10) box codes (metres); learned (B,N,K_l,3) offsets in [-1,1] of the half sizes
    (along the heading, across it, up) or None -> keypoints (B,N,7+K_l,3), metres."""
    size = code[..., [3, 2, 5]].clamp(*LOG_SIZE_CLAMP).exp()  # (l, w, h)
    half = 0.5 * size
    unit = code.new_tensor([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=code.dtype)
    local = unit[None, None] * half[:, :, None]  # (B,N,7,3) box frame: along, across, up
    if learned is not None:
        local = torch.cat([local, learned * half[:, :, None]], 2)
    heading = F.normalize(torch.stack([code[..., 7], code[..., 6]], -1), dim=-1, eps=1e-6)  # (cos, sin)
    c, s = heading[..., 0:1], heading[..., 1:2]
    # the heading is along +x at yaw 0; "across" is the left (counter-clockwise) normal
    x = code[..., 0:1] + local[..., 0] * c - local[..., 1] * s
    y = code[..., 1:2] + local[..., 0] * s + local[..., 1] * c
    z = code[..., 4:5] + local[..., 2]
    return torch.stack([x, y, z], -1)


def polyline_keypoints(points: torch.Tensor) -> torch.Tensor:
    """points (B,N,P,2) normalised -> (B,N,P,3) metres at z = 0."""
    xy = denormalize_xy(points)
    return torch.cat([xy, xy.new_zeros(*xy.shape[:-1], 1)], -1)


def ego_to_camera(cam2ego: torch.Tensor) -> torch.Tensor:
    """cam2ego (B,V,4,4) -> its inverse, ego -> camera (inverted in float64 once per frame)."""
    return torch.linalg.inv(cam2ego.double()).float()


def project_to_cameras(points: torch.Tensor, intrinsics: torch.Tensor, ego2cam: torch.Tensor, image_hw: tuple[int, int]):
    """points (B,N,K,3) ego frame (m); intrinsics (B,V,3,3) for images of ``image_hw``; ego2cam (B,V,4,4)
    (``ego_to_camera``) -> uv (B,V,N,K,2) in [0,1] where visible, visible (B,V,N,K) bool."""
    h, w = image_hw
    ego2cam = ego2cam.to(points.dtype)
    cam = torch.einsum("bvij,bnkj->bvnki", ego2cam[..., :3, :3], points) + ego2cam[:, :, None, None, :3, 3]
    pix = torch.einsum("bvij,bvnkj->bvnki", intrinsics.to(points.dtype), cam)
    depth = pix[..., 2]
    uv = pix[..., :2] / depth.clamp(min=DEPTH_EPS)[..., None] / pix.new_tensor([w, h])
    visible = (depth > DEPTH_EPS) & (uv > 0).all(-1) & (uv < 1).all(-1)
    return torch.where(visible[..., None], uv, torch.full_like(uv, -2.0)), visible


def project_to_raster(points: torch.Tensor):
    """points (B,N,K,3) -> uv (B,1,N,K,2) on the BEV grid, visible (B,1,N,K): inside the perception range."""
    uv = normalize_xy(points[..., :2])
    visible = (uv > 0).all(-1) & (uv < 1).all(-1)
    return uv[:, None], visible[:, None]


class DeformableFeatureAggregation(nn.Module):
    """query (B,N,D) (instance feature + anchor embedding), uv (B,V,N,K,2), visible (B,V,N,K),
    features (B,V,D,h,w) -> (B,N,D). ``views`` V and ``keypoints`` K fix the weight layout; G groups."""

    def __init__(self, dim: int, groups: int, views: int, keypoints: int, learned_keypoints: int = 0):
        super().__init__()
        self.dim, self.groups, self.views, self.keypoints = dim, groups, views, keypoints
        self.learned = learned_keypoints
        self.weights = nn.Linear(dim, groups * views * keypoints)
        self.offsets = nn.Linear(dim, learned_keypoints * 3) if learned_keypoints else None
        self.value_proj = nn.Conv2d(dim, dim, 1)
        self.output_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)
        if self.offsets is not None:
            nn.init.zeros_(self.offsets.weight)
            nn.init.uniform_(self.offsets.bias, -0.5, 0.5)

    def learned_offsets(self, query: torch.Tensor) -> torch.Tensor | None:
        """(B,N,K_l,3) in [-1,1] (of the half box), or None without learned keypoints."""
        if self.offsets is None:
            return None
        return torch.tanh(self.offsets(query)).view(*query.shape[:2], self.learned, 3)

    def forward(self, query: torch.Tensor, uv: torch.Tensor, visible: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        b, v, d, fh, fw = features.shape
        n, k = uv.shape[2], uv.shape[3]
        g = self.groups
        value = self.value_proj(features.flatten(0, 1))  # (B*V,D,h,w)
        grid = (2.0 * uv - 1.0).reshape(b * v, n, k, 2)
        sampled = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (B*V,D,N,K)
        sampled = sampled.view(b, v, g, d // g, n, k)
        logits = self.weights(query).view(b, n, g, v, k)
        seen = visible.permute(0, 2, 1, 3)[:, :, None]  # (B,N,1,V,K)
        w = logits.masked_fill(~seen, -1e4).flatten(3).softmax(-1).view(b, n, g, v, k) * seen.to(logits.dtype)
        out = torch.einsum("bngvk,bvgcnk->bngc", w, sampled).reshape(b, n, d)
        return self.output_proj(out)
