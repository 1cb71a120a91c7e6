"""Motion decoder (VAD): 6 modes x 6 steps for every object query.

Motion query (B,Q*K,D) = object query (after the ``objects_before_motion`` site) + a learned mode
embedding. One agent-agent self-attention layer over all Q*K motion queries (keys carry a
position embedding of the agent's detected centre), then one agent-map cross-attention layer
into the map elements (after ``map_before_motion``), whose keys carry a small polyline encoder
of the element's predicted points (a per-point MLP, max-pooled over the points, as VAD's
LaneNet). Both layers are post-norm transformer layers with an FFN.
[agent-agent output, agent-map output] (2D) -> trajectory MLP (per-step offsets, metres) and
mode-score MLP. The agent feature handed to planning is MLP(concat over the K modes) (B,Q,D)
(VAD's ``agent_fus_mlp``).

Which map elements each motion query reads (``motion_map_keys``):
  "near_confident" (default, VAD's ``select_and_pad_pred_map``): the elements whose map score
      (sigmoid, max over classes) is > ``motion_map_threshold`` (0.5) and whose position lies
      within ``motion_map_distance`` (0.2, normalised BEV units as VAD's ``dis_thresh``) of the
      agent; an element's position is its point nearest the ego, taken relative to the agent
      (VAD's ``pe_normalization``), so the key says where the lane is *for this agent*; a zero
      null key at normalised (1, 1) is always appended (VAD's ``use_fix_pad``), so an agent with
      no lane nearby still has a key. Deviation: VAD's code measures "nearest the ego" from
      normalised (0, 0), a corner of the BEV; we measure it from the ego (0.5, 0.5), which we read
      as the intent.
  "all" (our earlier variant): every element, keys carrying the polyline encoding of its
      absolute points; soft, no selection.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.model.deformable import FFN
from causalvad.model.detection import CLS_BIAS_INIT


def point_mlp(in_dim: int, dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))


def nearest_point(points: torch.Tensor) -> torch.Tensor:
    """(B,M,P,2) normalised polyline points -> (B,M,2) each element's point nearest the ego (0.5, 0.5)."""
    nearest = (points - points.new_tensor([0.5, 0.5])).norm(dim=-1).argmin(-1)
    return points.gather(2, nearest[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)


class PolylineEncoder(nn.Module):
    """points (B,M,P,2) normalised -> (B,M,D): per-point MLP, max over the P points."""

    def __init__(self, dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(2, dim), nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.mlp(points).max(dim=2)[0]


class AttentionLayer(nn.Module):
    """Post-norm attention + FFN: query (B,N,D) attends keys (B,S,D) with values (B,S,D).
    Returns the new query and the attention weights averaged over heads (B,N,S)."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)
        self.ffn = FFN(dim, ffn_dim, dropout)

    def forward(self, query, key, value, query_pos=None, key_pos=None, need_weights: bool = False, key_padding_mask=None):
        """key_padding_mask (B,S) bool: True keys are ignored (at least one key per row must stay)."""
        q = query if query_pos is None else query + query_pos
        k = key if key_pos is None else key + key_pos
        out, weights = self.attn(q, k, value, need_weights=need_weights, average_attn_weights=True, key_padding_mask=key_padding_mask)
        return self.finish(query, out), weights

    def finish(self, query: torch.Tensor, attended: torch.Tensor) -> torch.Tensor:
        """The residual, norms and FFN after the attention output ``attended`` (B,N,D)."""
        query = self.norm1(query + self.drop(attended))
        return self.norm2(self.ffn(query))


def per_agent_key_attention(attn: nn.MultiheadAttention, pos_mlp: nn.Sequential, query: torch.Tensor, keys: torch.Tensor,
                            key_xy: torch.Tensor, ignore: torch.Tensor) -> torch.Tensor:
    """``attn`` for queries whose keys carry a per-agent position: query (B,Q,K,D) (the K modes of Q
    agents, at the agent's own origin), keys (B,S,D) shared by every agent, key_xy (B,Q,S,2) each
    key's position relative to the agent, ignore (B,Q,S) bool -> (B,Q,K,D) after ``out_proj``.

    The same as running ``attn`` per agent with keys ``keys + pos_mlp(key_xy)``, values ``keys`` and
    queries ``query + pos_mlp(0)`` (the form ``nn.MultiheadAttention`` takes, with the keys copied
    Q times), but the value projection runs once per frame instead of once per agent, and the key
    position's last linear layer is folded into the key projection (W_k (W_2 h + b_2) = (W_k W_2) h
    + W_k b_2): two (B*Q*S, D) matmuls fewer. The attention weights get ``attn``'s dropout.
    """
    b, q, k, d = query.shape
    heads = attn.num_heads
    dh = d // heads
    w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
    b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
    first, last = pos_mlp[0], pos_mlp[2]
    query_pos = pos_mlp(query.new_zeros(1, 2))  # (1,D): every agent sits at its own origin
    qh = F.linear(query + query_pos, w_q, b_q).view(b, q, k, heads, dh)
    hidden = F.relu(first(key_xy))  # (B,Q,S,D)
    kh = F.linear(keys, w_k)[:, None] + F.linear(hidden, w_k @ last.weight, w_k @ last.bias + b_k)
    vh = F.linear(keys, w_v, b_v).view(b, -1, heads, dh)  # (B,S,heads,dh)
    scores = torch.einsum("bqkhc,bqshc->bqhks", qh, kh.view(b, q, -1, heads, dh)) * dh ** -0.5
    weights = scores.masked_fill(ignore[:, :, None, None, :], float("-inf")).softmax(-1)
    weights = F.dropout(weights, attn.dropout, attn.training)
    out = torch.einsum("bqhks,bshc->bqkhc", weights, vh).reshape(b, q, k, d)
    return attn.out_proj(out)


@dataclass
class MotionOutputs:
    offsets: torch.Tensor          # (B,Q,K,T,2) per-step displacements, metres
    trajs_rel: torch.Tensor        # (B,Q,K,T,2) positions relative to the agent's centre (cumsum)
    scores: torch.Tensor           # (B,Q,K) mode logits
    agent_features: torch.Tensor   # (B,Q,D) to planning (before ``agents_before_planning``)


class MotionDecoder(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg.embed_dim
        self.k, self.t = cfg.num_modes, cfg.future_steps
        self.mode_embed = nn.Embedding(self.k, d)
        self.agent_pos = point_mlp(2, d)
        self.agent_agent = AttentionLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout)
        self.map_keys = cfg.motion_map_keys
        self.map_threshold, self.map_distance = cfg.motion_map_threshold, cfg.motion_map_distance
        # map keys' position embedding: the element's position relative to the agent (near_confident)
        # or the polyline encoding of its absolute points (all); only the one in use is built
        self.map_pos = point_mlp(2, d) if self.map_keys == "near_confident" else None
        self.polyline = PolylineEncoder(d) if self.map_keys == "all" else None
        self.agent_map = AttentionLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout)
        self.traj_head = nn.Sequential(nn.Linear(2 * d, 2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, self.t * 2))
        self.score_head = nn.Sequential(nn.Linear(2 * d, 2 * d), nn.LayerNorm(2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, 1))
        self.agent_fuse = nn.Sequential(nn.Linear(self.k * 2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, d))
        nn.init.constant_(self.score_head[-1].bias, CLS_BIAS_INIT)  # focal prior 0.01, as the class heads

    def near_map(self, motion, map_elements, agent_xy, map_points, map_scores):
        """VAD's per-agent map selection: motion (B,Q*K,D) -> its agent-map output (B,Q*K,D).
        Each of the Q*K motion queries attends to its own agent's M+1 keys (masked as above); the
        K modes of an agent share those keys, so attention runs per agent with K queries."""
        b, m, d = map_elements.shape
        q = agent_xy.shape[1]
        rel = nearest_point(map_points)[:, None] - agent_xy[:, :, None]  # (B,Q,M,2) normalised, relative to the agent
        ignore = (rel.norm(dim=-1) > self.map_distance) | (map_scores <= self.map_threshold)[:, None]  # (B,Q,M)
        key_xy = torch.cat([rel, rel.new_ones(b, q, 1, 2)], 2)  # (B,Q,M+1,2) the null key at (1, 1)
        keys = torch.cat([map_elements, map_elements.new_zeros(b, 1, d)], 1)  # (B,M+1,D)
        ignore = torch.cat([ignore, ignore.new_zeros(b, q, 1)], 2)
        out = per_agent_key_attention(self.agent_map.attn, self.map_pos, motion.view(b, q, self.k, d), keys, key_xy, ignore)
        return self.agent_map.finish(motion, out.view(b, q * self.k, d))

    def forward(self, objects: torch.Tensor, map_elements: torch.Tensor, agent_xy: torch.Tensor, map_points: torch.Tensor,
                map_scores: torch.Tensor | None = None) -> MotionOutputs:
        """objects (B,Q,D); map_elements (B,M,D); agent_xy (B,Q,2) normalised centres; map_points (B,M,P,2) normalised;
        map_scores (B,M) class probabilities (needed by ``motion_map_keys="near_confident"``)."""
        b, q, d = objects.shape
        motion = (objects[:, :, None, :] + self.mode_embed.weight[None, None]).reshape(b, q * self.k, d)
        pos = self.agent_pos(agent_xy)[:, :, None, :].expand(-1, -1, self.k, -1).reshape(b, q * self.k, d)
        motion, _ = self.agent_agent(motion, motion, motion, pos, pos)
        if self.map_keys == "near_confident":
            if map_scores is None:
                raise ValueError("MotionDecoder: motion_map_keys='near_confident' needs map_scores (B,M)")
            with_map = self.near_map(motion, map_elements, agent_xy, map_points, map_scores)
        else:
            with_map, _ = self.agent_map(motion, map_elements, map_elements, pos, self.polyline(map_points))
        hs = torch.cat([motion, with_map], -1).view(b, q, self.k, 2 * d)
        offsets = self.traj_head(hs).view(b, q, self.k, self.t, 2)
        scores = self.score_head(hs).squeeze(-1)
        agents = self.agent_fuse(hs.reshape(b, q, self.k * 2 * d))
        return MotionOutputs(offsets, offsets.cumsum(dim=-2), scores, agents)
