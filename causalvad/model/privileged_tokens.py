"""Ground-truth tokens of the privileged planner (causalvad/model/privileged.py): what each agent,
map element and the ego become before the transformer reads them.

Every feature is a fixed function of the batch's ``Inputs.privileged`` (``data.batch.PrivilegedView``)
and ``Inputs.ego_status``, scaled to about unit range; an MLP per token type embeds it to D.

Agent token (``AGENT_FEATURES`` + 3 H values, H = ``history_steps``), ego frame at t=0:
  x / 15, y / 30 (m); log w, log l, log h (m); sin yaw, cos yaw; vx / 10, vy / 10 (m/s);
  one-hot class (10, VAD's order); then the agent's past: for each of the H past key frames
  (t = -0.5 H ... -0.5 s) its displacement to now, (x_t - x_0) / 10 and (y_t - y_0) / 10 (m),
  and a flag, 1 where that past position is known. Past positions come from
  ``PrivilegedView.agent_history`` (B,N,H',2) (``DrivingSample.agent_history``); without it (see
  the module doc of privileged.py) every flag is 0 and the displacements 0, so the token holds
  the current state only and a braking lead shows only through its present speed.
Map token (2 P + 3, P = 20 points): the polyline's points, x / 15 and y / 30, then its class one-hot.
Ego token (5): vx / 10, vy / 10 (m/s), ax / 5, ay / 5 (m/s^2), yaw rate (rad/s).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.data.batch import PrivilegedView
from causalvad.geometry import DETECTION_CLASSES, MAP_CLASSES, MAP_POINTS, X_MAX, Y_MAX

AGENT_FEATURES = 9 + len(DETECTION_CLASSES)  # before the history columns
MAP_FEATURES = 2 * MAP_POINTS + len(MAP_CLASSES)
EGO_FEATURES = 5
POSITION_SCALE = (X_MAX, Y_MAX)  # 15 m across, 30 m along: the perception range's half-widths
SPEED_SCALE_MPS = 10.0
ACCEL_SCALE_MPS2 = 5.0
HISTORY_SCALE_M = 10.0


def nearest_rows(valid: torch.Tensor, distance: torch.Tensor, slots: int) -> torch.Tensor:
    """valid (B,N) bool, distance (B,N) m -> (B,slots) int64: the rows of the ``slots`` nearest valid
    entries, nearest first, -1 in the slots left empty."""
    b, n = valid.shape
    d = distance.masked_fill(~valid, float("inf"))
    if n < slots:
        d = torch.cat([d, d.new_full((b, slots - n), float("inf"))], 1)
    d, order = d.sort(dim=1, stable=True)
    return torch.where(torch.isfinite(d[:, :slots]), order[:, :slots], torch.full_like(order[:, :slots], -1))


def _gather_rows(x: torch.Tensor, rows: torch.Tensor, fill) -> torch.Tensor:
    """x (B,N,...) and rows (B,S) (-1 = empty) -> (B,S,...) with ``fill`` in the empty slots."""
    idx = rows.clamp(min=0).view(*rows.shape, *([1] * (x.ndim - 2))).expand(-1, -1, *x.shape[2:])
    out = x.gather(1, idx)
    empty = (rows < 0).view(*rows.shape, *([1] * (x.ndim - 2)))
    return out.masked_fill(empty, fill)


def fixed_slots(view: PrivilegedView, agent_slots: int, map_slots: int):
    """The view cut or padded to ``agent_slots`` agents and ``map_slots`` map elements, each the
    nearest to the ego (agents by centre, map elements by their nearest point), nearest first, so
    every frame's outputs have the same shape (``predict`` stacks them, as VAD's fixed queries).
    -> (view, agent_rows (B,Q), map_rows (B,M)): the GT row of each slot, -1 where empty."""
    agent_rows = nearest_rows(view.box_mask.bool(), view.boxes[..., :2].float().norm(dim=-1), agent_slots)
    map_rows = nearest_rows(view.map_mask.bool(), view.map_polylines.float().norm(dim=-1).min(-1)[0], map_slots)
    cut = PrivilegedView(
        boxes=_gather_rows(view.boxes, agent_rows, 0.0), velocities=_gather_rows(view.velocities, agent_rows, 0.0),
        labels=_gather_rows(view.labels, agent_rows, -1), box_mask=agent_rows >= 0,
        map_polylines=_gather_rows(view.map_polylines, map_rows, 0.0), map_labels=_gather_rows(view.map_labels, map_rows, -1),
        map_mask=map_rows >= 0,
        agent_history=None if view.agent_history is None else _gather_rows(view.agent_history, agent_rows, 0.0),
    )
    return cut, agent_rows, map_rows


def agent_features(view: PrivilegedView, history_steps: int) -> torch.Tensor:
    """-> (B,N,AGENT_FEATURES + 3 H) float32 (module doc); padded rows are zeros."""
    boxes, vel = view.boxes.float(), view.velocities.float()
    scale = boxes.new_tensor(POSITION_SCALE)
    size = boxes[..., 3:6].clamp(min=1e-2).log()
    yaw = boxes[..., 6]
    cls = F.one_hot(view.labels.clamp(min=0), len(DETECTION_CLASSES)).to(boxes.dtype)
    b, n = boxes.shape[:2]
    past = boxes.new_zeros(b, n, history_steps, 2)
    known = boxes.new_zeros(b, n, history_steps)
    if view.agent_history is not None and view.agent_history.shape[2] > 0:
        hist = view.agent_history.float()[:, :, -history_steps:]  # the most recent H past frames
        h = hist.shape[2]
        past[:, :, history_steps - h:] = (hist - boxes[:, :, None, :2]) / HISTORY_SCALE_M
        known[:, :, history_steps - h:] = 1.0
    feats = torch.cat([boxes[..., :2] / scale, size, yaw.sin()[..., None], yaw.cos()[..., None], vel / SPEED_SCALE_MPS, cls,
                       past.flatten(2), known], -1)
    return feats * view.box_mask[..., None].to(feats.dtype)


def map_features(view: PrivilegedView) -> torch.Tensor:
    """-> (B,M,MAP_FEATURES) float32 (module doc); padded rows are zeros."""
    pts = view.map_polylines.float() / view.map_polylines.new_tensor(POSITION_SCALE).float()
    cls = F.one_hot(view.map_labels.clamp(min=0), len(MAP_CLASSES)).to(pts.dtype)
    feats = torch.cat([pts.flatten(2), cls], -1)
    return feats * view.map_mask[..., None].to(feats.dtype)


def ego_features(ego_status: torch.Tensor) -> torch.Tensor:
    """ego_status (B,5) vx, vy, ax, ay, yaw rate -> (B,5) scaled (module doc)."""
    s = ego_status.float()
    return torch.cat([s[:, 0:2] / SPEED_SCALE_MPS, s[:, 2:4] / ACCEL_SCALE_MPS2, s[:, 4:5]], -1)


def token_mlp(in_dim: int, dim: int) -> nn.Sequential:
    """Features (...,in_dim) -> token (...,dim): Linear -> ReLU -> Linear -> LayerNorm."""
    return nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim), nn.LayerNorm(dim))


class TokenEmbedding(nn.Module):
    """PrivilegedView + ego status -> agent tokens (B,N,D), map tokens (B,M,D), ego token (B,D).

    ``use_ego_status`` False (``model.ego_status="none"``): the ego token is a learned constant,
    nothing of the ego's motion reaches the planner. ``read_history`` False
    (``model.privileged.read_history=false``): the agent past is never read, even when present."""

    def __init__(self, dim: int, history_steps: int, use_ego_status: bool, read_history: bool = True):
        super().__init__()
        self.history_steps, self.read_history = history_steps, read_history
        self.agent = token_mlp(AGENT_FEATURES + 3 * history_steps, dim)
        self.map = token_mlp(MAP_FEATURES, dim)
        self.ego = token_mlp(EGO_FEATURES, dim) if use_ego_status else None
        self.ego_query = nn.Parameter(torch.zeros(1, dim))
        nn.init.normal_(self.ego_query, std=0.02)

    def forward(self, view: PrivilegedView, ego_status: torch.Tensor):
        if not self.read_history:  # the ablation: the same columns, always flagged unknown
            view = dataclasses.replace(view, agent_history=None)
        agents = self.agent(agent_features(view, self.history_steps))
        map_tokens = self.map(map_features(view))
        ego = self.ego_query.expand(ego_status.shape[0], -1)
        if self.ego is not None:
            ego = ego + self.ego(ego_features(ego_status))
        return agents, map_tokens, ego
