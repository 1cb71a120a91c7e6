"""SparseDrive's parallel motion planner: agents and the ego are instances of one set, updated by
the same layers at the same time; the motion and planning heads read the result in parallel.

Ego instance (``EgoInstance``): its anchor is the ego box (0.5 m ahead of the origin, 1.85 x
4.084 m, heading +y) whose velocity is the ego status the *previous* frame predicted (SparseDrive;
zero at a scene start); its feature comes from the sensors: the raster feature map sampled at
the ego box's keypoints (raster presets) or the front camera's feature map averaged (camera
presets, SparseDrive's choice). The ego status (vx, vy, ax, ay, yaw rate) is predicted from the
final ego feature (``status`` head). ``ego_status``: "none" (SparseDrive) reads nothing from the
CAN bus; "can_bus" adds the CAN-bus MLP (VAD's) to the ego feature; "can_bus_planner" also
concatenates the 5-d measured ego status to the planning head's input (VAD's leak, for study).

One layer, for agents A (B,Q,D) and the ego E (B,1,D), anchors embedded as positions (post-norm):
  1. agent-temporal cross-attention: each instance reads its own memory queue (its features of
     the last ``queue_length`` frames, instance_bank.py) and itself (so a fresh one reads something)
  2. interaction: agents attend to [A; E]; the ego attends to [A'; E] with
     A' = site agents_before_planning(A) (the paper's planning-side IDM on the agents)
  3. map cross-attention to the ``map_topk`` most confident map instances: agents read M'
     (site map_before_motion), the ego reads M'' (site map_before_planning)
  4. FFN
The motion-side site objects_before_motion is applied by the caller to A before the first layer.
Heads: motion, per agent and mode (K learned mode embeddings): offsets (T,2) cumulated into
positions relative to the agent, and a mode score; planning, per command and mode (3 x
``plan_modes`` embeddings on the ego): offsets and a score.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.geometry import MAP_POINTS
from causalvad.model.bev_embedding import CanBusMLP
from causalvad.model.deformable import FFN
from causalvad.model.detection import CLS_BIAS_INIT
from causalvad.model.sparse.deformable_aggregation import box_keypoints, project_to_raster
from causalvad.model.sparse.perception import BoxAnchorEncoder, PolylineAnchorEncoder

EGO_SIZE_M = (1.85, 4.084, 1.5)  # w, l, h (VAD_SPEC's ego box; the height only sizes keypoints)
EGO_CENTRE_Y_M = 0.5


def traj_head(in_dim: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, 2 * in_dim), nn.ReLU(inplace=True), nn.Linear(2 * in_dim, out))


def score_head(dim: int) -> nn.Sequential:
    head = nn.Sequential(nn.Linear(dim, dim), nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, 1))
    nn.init.constant_(head[-1].bias, CLS_BIAS_INIT)
    return head


def ego_anchor(status: torch.Tensor) -> torch.Tensor:
    """status (B,5) (vx, vy m/s first) -> the ego's box code (B,10)."""
    b = status.shape[0]
    w, l, h = (math.log(s) for s in EGO_SIZE_M)
    fixed = status.new_tensor([0.0, EGO_CENTRE_Y_M, w, l, 0.0, h, 1.0, 0.0]).expand(b, -1)
    return torch.cat([fixed, status[:, 0:2]], -1)


class EgoInstance(nn.Module):
    """Sensor features (B,V,D,h,w) [+ can_bus (B,18)] -> the ego feature (B,D)."""

    def __init__(self, cfg):
        super().__init__()
        d = cfg.embed_dim
        self.camera = cfg.bev_encoder == "camera"
        self.proj = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d))
        self.can_bus_mlp = CanBusMLP(d, cfg.can_bus_dim) if cfg.ego_status != "none" else None

    def forward(self, features: torch.Tensor, can_bus: torch.Tensor) -> torch.Tensor:
        if self.camera:
            feat = features[:, 0].mean((-2, -1))  # CAM_FRONT, averaged over the image
        else:
            kp = box_keypoints(ego_anchor(features.new_zeros(features.shape[0], 5))[:, None])  # (B,1,7,3)
            uv, _ = project_to_raster(kp)
            grid = 2.0 * uv[:, 0] - 1.0  # (B,1,7,2)
            feat = F.grid_sample(features[:, 0], grid, mode="bilinear", padding_mode="zeros", align_corners=False).mean((-2, -1))
        feat = self.proj(feat)
        if self.can_bus_mlp is not None:
            feat = feat + self.can_bus_mlp(can_bus.float())
        return feat


class JointLayer(nn.Module):
    """One agent / ego layer (module doc). Returns new agents (B,Q,D), ego (B,1,D), the A' it read,
    and the ego's attention weights over the agents (B,Q) and the map keys (B,Km)."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float, queue: int):
        super().__init__()
        self.temporal = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.interact = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.map_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.age = nn.Embedding(queue + 1, dim)  # key position: how many frames ago (0 = now)
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(4))
        self.drop = nn.Dropout(dropout)
        self.ffn = FFN(dim, ffn_dim, dropout)

    def forward(self, agents, ego, pos, memory, memory_valid, map_motion, map_planning, map_pos, site):
        b, q, d = agents.shape
        x = torch.cat([agents, ego], 1)  # (B,Q+1,D)
        n, lq = q + 1, memory.shape[2]
        keys = torch.cat([memory, x[:, :, None]], 2).reshape(b * n, lq + 1, d)
        age = self.age.weight.flip(0)[None]  # column j of the queue is lq - j frames old
        mask = torch.cat([~memory_valid, memory_valid.new_zeros(b, n, 1)], 2).reshape(b * n, lq + 1)
        out = self.temporal((x + pos).reshape(b * n, 1, d), keys + age, keys, key_padding_mask=mask, need_weights=False)[0]
        x = self.norms[0](x + self.drop(out.view(b, n, d)))

        agents, ego = x[:, :q], x[:, q:]
        qk = x + pos
        out_a = self.interact(qk[:, :q], qk, x, need_weights=False)[0]
        seen = site(agents)  # A' (B,Q,D)
        ego_keys = torch.cat([seen, ego], 1)
        out_e, w_agents = self.interact(qk[:, q:], ego_keys + pos, ego_keys, need_weights=True)
        x = self.norms[1](x + self.drop(torch.cat([out_a, out_e], 1)))

        qk = x + pos
        out_a = self.map_attn(qk[:, :q], map_motion + map_pos, map_motion, need_weights=False)[0]
        out_e, w_map = self.map_attn(qk[:, q:], map_planning + map_pos, map_planning, need_weights=True)
        x = self.norms[2](x + self.drop(torch.cat([out_a, out_e], 1)))
        x = self.norms[3](self.ffn(x))
        return x[:, :q], x[:, q:], seen, w_agents[:, 0, :q], w_map[:, 0]


@dataclass
class PlannerOutputs:
    motion_rel: torch.Tensor       # (B,Q,K,T,2) positions relative to the agent (m)
    motion_scores: torch.Tensor    # (B,Q,K) logits
    plan_modes: torch.Tensor       # (B,C,Ke,T,2) ego positions (m)
    plan_scores: torch.Tensor      # (B,C,Ke) logits
    plan_queries: torch.Tensor     # (B,C*Ke,D) the planning mode queries (SparseDrive-I refines them)
    agents: torch.Tensor           # (B,Q,D) final agent features
    agents_seen: torch.Tensor      # (B,Q,D) A' of the last layer (what the ego read)
    ego: torch.Tensor              # (B,D) final ego feature
    ego_status: torch.Tensor       # (B,5) predicted
    agent_pos: torch.Tensor        # (B,Q,D) agent anchor embeddings
    map_pos: torch.Tensor          # (B,Km,D) embeddings of the selected map instances' points
    agent_attention: torch.Tensor  # (B,Q)
    map_attention: torch.Tensor    # (B,Km)


class MotionPlanner(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg.embed_dim
        sp = cfg.sparse
        self.k, self.t, self.c, self.ke = cfg.num_modes, cfg.future_steps, cfg.num_commands, sp.plan_modes
        self.use_ego_status = cfg.ego_status == "can_bus_planner"
        self.ego = EgoInstance(cfg)
        self.anchor_embed = BoxAnchorEncoder(d)
        self.map_embed = PolylineAnchorEncoder(MAP_POINTS, d)
        self.layers = nn.ModuleList(JointLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout, sp.queue_length) for _ in range(sp.motion_layers))
        self.motion_modes = nn.Embedding(self.k, d)
        self.plan_modes = nn.Embedding(self.c * self.ke, d)
        self.motion_traj = traj_head(d, self.t * 2)
        self.motion_score = score_head(d)
        plan_in = d + (cfg.ego_status_dim if self.use_ego_status else 0)
        self.plan_traj = traj_head(plan_in, self.t * 2)
        self.plan_score = score_head(plan_in)
        self.status = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, cfg.ego_status_dim))

    def plan_head(self, queries: torch.Tensor, ego_status: torch.Tensor):
        """queries (B,C*Ke,D) -> offsets (B,C,Ke,T,2), scores (B,C,Ke)."""
        b = queries.shape[0]
        if self.use_ego_status:
            queries = torch.cat([queries, ego_status[:, None].expand(-1, queries.shape[1], -1)], -1)
        offsets = self.plan_traj(queries).view(b, self.c, self.ke, self.t, 2)
        return offsets, self.plan_score(queries).view(b, self.c, self.ke)

    def forward(self, agents, agent_anchor, map_motion, map_planning, map_points, features, inputs, prev_status,
                memory, memory_valid, site) -> PlannerOutputs:
        """agents (B,Q,D) after objects_before_motion; agent_anchor (B,Q,10) detached boxes; map_motion
        (B,Km,D) after map_before_motion, map_planning (B,Km,D) after map_before_planning, map_points
        (B,Km,20,2) normalised: the selected map instances; features (B,V,D,h,w); prev_status (B,5);
        memory (B,Q+1,L,D), memory_valid (B,Q+1,L); ``site`` the agents_before_planning site."""
        b, q, d = agents.shape
        ego = self.ego(features, inputs.can_bus)[:, None]
        pos = self.anchor_embed(torch.cat([agent_anchor, ego_anchor(prev_status)[:, None]], 1))
        map_pos = self.map_embed(map_points)
        for layer in self.layers:
            agents, ego, seen, w_a, w_m = layer(agents, ego, pos, memory, memory_valid, map_motion, map_planning, map_pos, site)
        agent_pos, ego_pos = pos[:, :q], pos[:, q:]
        mq = (agents + agent_pos)[:, :, None] + self.motion_modes.weight[None, None]  # (B,Q,K,D)
        motion = self.motion_traj(mq).view(b, q, self.k, self.t, 2).cumsum(-2)
        pq = (ego + ego_pos) + self.plan_modes.weight[None]  # (B,C*Ke,D)
        offsets, scores = self.plan_head(pq, inputs.ego_status.float())
        return PlannerOutputs(
            motion_rel=motion, motion_scores=self.motion_score(mq).squeeze(-1), plan_modes=offsets.cumsum(-2), plan_scores=scores,
            plan_queries=pq, agents=agents, agents_seen=seen, ego=ego[:, 0], ego_status=self.status(ego[:, 0]),
            agent_pos=agent_pos, map_pos=map_pos, agent_attention=w_a, map_attention=w_m,
        )
