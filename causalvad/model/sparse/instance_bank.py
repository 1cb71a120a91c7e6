"""SparseDrive's temporal instance bank, carried between frames as one packed tensor.

What one frame hands the next (``BankState``): the top ``temporal_det`` detection instances
(feature (D), box code (10) in the previous ego frame, confidence), the top ``temporal_map`` map
instances (feature, points (P,2) normalised, confidence), the instance memory queue of the motion
planner (the last ``queue_length`` agent features of every carried detection instance, and the
ego's), and the ego status the previous frame predicted. The model returns it packed as
``outputs.bev`` (B,R,F) and takes it back as ``prev_bev``: the engine's temporal queue
(engine/temporal_queue.py) and frame-by-frame inference (engine/inference.py) carry it exactly
as they carry VAD's previous BEV, with ``scene_start`` meaning "no previous state" (a
``torch.where``: the rows of such samples are never read).

Ego-motion compensation (``EgoMotion``), from the current frame's ``can_bus`` as the VAD BEV warp
reads it (bev_embedding.align_previous_bev): [0:2] the ego's translation since the previous key
frame (global frame, m), [16] its current yaw (rad), [17] the yaw change (degrees). With
right(a) = (sin a, -cos a) and forward(a) = (cos a, sin a), a point (x, y) of the previous ego
frame is at g = x right(yaw_prev) + y forward(yaw_prev) from the previous ego position, so in the
current frame at ((g - delta) . right(yaw), (g - delta) . forward(yaw)): p_cur = R p_prev + t.
A carried box first moves by its own velocity over one key-frame interval (0.5 s: Sparse4D's
anchor projection), then its centre, heading (cos, sin) and velocity go through R (and t).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from causalvad.geometry import STEP_S, denormalize_xy, normalize_xy

ANCHOR_DIM = 10  # the box code: cx, cy, log w, log l, cz, log h, sin, cos, vx, vy
EGO_STATUS_DIM = 5


@dataclass
class EgoMotion:
    """p_cur = rotation (B,2,2) @ p_prev + translation (B,2), metres, ego frames (x right, y forward)."""

    rotation: torch.Tensor
    translation: torch.Tensor

    @classmethod
    def from_can_bus(cls, can_bus: torch.Tensor) -> "EgoMotion":
        can_bus = can_bus.float()
        delta, yaw = can_bus[:, 0:2], can_bus[:, 16]
        yaw_prev = yaw - can_bus[:, 17] * (math.pi / 180.0)
        right, fwd = torch.stack([yaw.sin(), -yaw.cos()], -1), torch.stack([yaw.cos(), yaw.sin()], -1)
        right_p, fwd_p = torch.stack([yaw_prev.sin(), -yaw_prev.cos()], -1), torch.stack([yaw_prev.cos(), yaw_prev.sin()], -1)
        now = torch.stack([right, fwd], 1)          # (B,2,2) rows: the current axes in global
        before = torch.stack([right_p, fwd_p], 2)   # (B,2,2) columns: the previous axes in global
        return cls(now @ before, -(now @ delta[..., None])[..., 0])

    def points(self, xy: torch.Tensor) -> torch.Tensor:
        """(B,...,2) previous-frame positions (m) -> current frame."""
        b = xy.shape[0]
        flat = xy.reshape(b, -1, 2)
        out = flat @ self.rotation.transpose(1, 2) + self.translation[:, None]
        return out.reshape(xy.shape)

    def vectors(self, v: torch.Tensor) -> torch.Tensor:
        """(B,...,2) directions or velocities -> current frame (rotation only)."""
        b = v.shape[0]
        return (v.reshape(b, -1, 2) @ self.rotation.transpose(1, 2)).reshape(v.shape)

    def boxes(self, code: torch.Tensor, dt: float = STEP_S) -> torch.Tensor:
        """Box codes (B,N,10) of the previous frame -> the current frame, moved by their velocity over ``dt`` s."""
        centre = code[..., 0:2] + code[..., 8:10] * dt
        heading = self.vectors(torch.stack([code[..., 7], code[..., 6]], -1))  # (cos, sin)
        vel = self.vectors(code[..., 8:10])
        return torch.cat([self.points(centre), code[..., 2:6], heading[..., 1:2], heading[..., 0:1], vel], -1)

    def map_points(self, points: torch.Tensor) -> torch.Tensor:
        """(B,N,P,2) normalised points of the previous frame -> normalised in the current frame (may leave [0,1])."""
        return normalize_xy(self.points(denormalize_xy(points)))


@dataclass
class BankState:
    """det_feat (B,Kd,D), det_anchor (B,Kd,10), det_conf (B,Kd); map_feat (B,Km,D), map_points
    (B,Km,P,2) normalised, map_conf (B,Km); memory (B,Kd+1,L,D) and memory_valid (B,Kd+1,L) bool
    (row Kd is the ego's, column L-1 the newest); ego_status (B,5). Frames of the previous ego frame."""

    det_feat: torch.Tensor
    det_anchor: torch.Tensor
    det_conf: torch.Tensor
    map_feat: torch.Tensor
    map_points: torch.Tensor
    map_conf: torch.Tensor
    memory: torch.Tensor
    memory_valid: torch.Tensor
    ego_status: torch.Tensor


class StateLayout:
    """Where each part of a ``BankState`` sits in the packed (B,R,F) tensor: rows of detections,
    map instances, memory slots and one ego-status row; F = D + max(11, 2P+1, 1) columns."""

    def __init__(self, dim: int, k_det: int, k_map: int, map_points: int, queue: int):
        self.d, self.k_det, self.k_map, self.p, self.queue = dim, k_det, k_map, map_points, queue
        self.extra = max(ANCHOR_DIM + 1, 2 * map_points + 1, EGO_STATUS_DIM)
        self.width = dim + self.extra
        self.rows = k_det + k_map + (k_det + 1) * queue + 1

    def pack(self, s: BankState) -> torch.Tensor:
        b, d = s.det_feat.shape[0], self.d
        out = s.det_feat.new_zeros(b, self.rows, self.width)
        r = 0
        out[:, r:r + self.k_det, :d] = s.det_feat
        out[:, r:r + self.k_det, d:d + ANCHOR_DIM] = s.det_anchor
        out[:, r:r + self.k_det, d + ANCHOR_DIM] = s.det_conf
        r += self.k_det
        out[:, r:r + self.k_map, :d] = s.map_feat
        out[:, r:r + self.k_map, d:d + 2 * self.p] = s.map_points.flatten(2)
        out[:, r:r + self.k_map, d + 2 * self.p] = s.map_conf
        r += self.k_map
        n = (self.k_det + 1) * self.queue
        out[:, r:r + n, :d] = s.memory.flatten(1, 2)
        out[:, r:r + n, d] = s.memory_valid.flatten(1).to(out.dtype)
        r += n
        out[:, r, d:d + EGO_STATUS_DIM] = s.ego_status
        return out

    def unpack(self, t: torch.Tensor) -> BankState:
        if t.ndim != 3 or t.shape[1:] != (self.rows, self.width):
            raise ValueError(f"prev_bev (the packed instance bank) has shape {tuple(t.shape)}, expected (B,{self.rows},{self.width})")
        b, d = t.shape[0], self.d
        r = 0
        det = t[:, r:r + self.k_det]
        r += self.k_det
        mp = t[:, r:r + self.k_map]
        r += self.k_map
        n = (self.k_det + 1) * self.queue
        mem = t[:, r:r + n]
        r += n
        return BankState(
            det_feat=det[..., :d], det_anchor=det[..., d:d + ANCHOR_DIM], det_conf=det[..., d + ANCHOR_DIM],
            map_feat=mp[..., :d], map_points=mp[..., d:d + 2 * self.p].reshape(b, self.k_map, self.p, 2), map_conf=mp[..., d + 2 * self.p],
            memory=mem[..., :d].reshape(b, self.k_det + 1, self.queue, d),
            memory_valid=mem[..., d].reshape(b, self.k_det + 1, self.queue) > 0.5,
            ego_status=t[:, r, d:d + EGO_STATUS_DIM],
        )


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B,N,...) and index (B,K) int64 -> (B,K,...)."""
    shape = index.shape + (1,) * (x.ndim - 2)
    return x.gather(1, index.view(shape).expand(*index.shape, *x.shape[2:]))


def topk_rows(conf: torch.Tensor, k: int) -> torch.Tensor:
    """(B,N) confidences -> (B,k) indices of the k largest, best first (ties: the lower index)."""
    return conf.topk(k, dim=1, sorted=True).indices


def carried_confidence(conf: torch.Tensor, prev_conf: torch.Tensor | None, has_prev: torch.Tensor, decay: float) -> torch.Tensor:
    """The confidence the bank ranks by: conf (B,N) now; the first Kd (the carried rows) keep
    max(decay * prev_conf, conf) where ``has_prev`` (B,) (an instance seen confidently before
    survives a frame or two of low scores)."""
    if prev_conf is None or prev_conf.shape[1] == 0:
        return conf
    k = prev_conf.shape[1]
    kept = torch.maximum(decay * prev_conf, conf[:, :k])
    kept = torch.where(has_prev[:, None], kept, conf[:, :k])
    return torch.cat([kept, conf[:, k:]], 1)
