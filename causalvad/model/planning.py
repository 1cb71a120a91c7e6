"""Planning decoder (VAD): one learned ego query; ego-agent cross-attention over all agents,
then ego-map cross-attention over all map elements (each a post-norm transformer layer with an
FFN, as VAD chains them); [ego-agent feature, ego-map feature] (2D) -> MLP -> 3 commands x 6
steps x 2 offsets (metres). Positions are the cumulated offsets; the command picks the head.

Key positions (``planning_map_keys``): an agent's is a position MLP of its detected centre; a map
element's, by default as VAD (``"nearest_point"``), a second position MLP (VAD's ``ego_map_pos_mlp``)
of the element's point nearest the ego; ``"polyline"`` (our earlier variant) encodes all its points
with a polyline encoder (a per-point MLP max-pooled, as in motion). The ego's position embedding in
each layer is that layer's position MLP (with polyline keys: the agents') at the ego origin (x=0,
y=0 -> normalised (0.5, 0.5)). Deviation: VAD's code embeds the ego at normalised (0, 0), a corner
of the BEV, and takes "nearest" from there; we take the ego itself, as motion does.

With ``ego_status = "can_bus_planner"`` the 5-d ego status is concatenated to the 2D feature
before the MLP (the leak that makes an AD-MLP shortcut possible).
The heads' attention weights (averaged over heads) are returned for inspection.

Which keys the ego query may read (VAD's ``select_and_pad_query``): agents and map elements whose
class score (sigmoid, max over classes) is <= ``planning_query_threshold`` are masked out, and
with ``planning_null_token`` a zero query at normalised position (1, 1) is always appended
(VAD's ``query_use_fix_pad``), so "no agent in range" is something the ego query can attend to
and a frame with nothing above the threshold still has a key. VAD-tiny: threshold 0.0, no pad
(every query is read). The weights returned cover the Q (or M) real queries (the null token's
share is 1 minus their sum).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from causalvad.model.motion import AttentionLayer, PolylineEncoder, nearest_point, point_mlp


@dataclass
class PlanningOutputs:
    plan_all: torch.Tensor       # (B,C,T,2) positions per command head, metres
    plan: torch.Tensor           # (B,T,2) the commanded head
    ego_query: torch.Tensor      # (B,D) the ego feature after ego-map attention
    agent_attention: torch.Tensor  # (B,Q)
    map_attention: torch.Tensor    # (B,M)


class PlanningDecoder(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg.embed_dim
        self.c, self.t = cfg.num_commands, cfg.future_steps
        self.use_ego_status = cfg.ego_status == "can_bus_planner"
        self.ego_query = nn.Embedding(1, d)
        self.pos = point_mlp(2, d)
        self.map_keys = cfg.planning_map_keys
        if self.map_keys == "nearest_point":
            self.map_pos = point_mlp(2, d)
        else:
            self.polyline = PolylineEncoder(d)
        self.ego_agent = AttentionLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout)
        self.ego_map = AttentionLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout)
        self.threshold = cfg.planning_query_threshold
        self.null_token = cfg.planning_null_token
        in_dim = 2 * d + (cfg.ego_status_dim if self.use_ego_status else 0)
        self.head = nn.Sequential(
            nn.Linear(in_dim, 2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, 2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, self.c * self.t * 2)
        )

    def _keys(self, queries, key_pos, scores, pos_mlp):
        """Queries (B,N,D), their position embedding (B,N,D), scores (B,N) or None -> (keys, key
        pos, key padding mask (B,N[+1]) or None) with VAD's selection and null token (placed by
        ``pos_mlp``, the layer's position MLP)."""
        mask = None if scores is None or self.threshold <= 0.0 else scores <= self.threshold
        if self.null_token:
            b = queries.shape[0]
            queries = torch.cat([queries, queries.new_zeros(b, 1, queries.shape[-1])], 1)
            key_pos = torch.cat([key_pos, pos_mlp(queries.new_ones(b, 1, 2))], 1)
            if mask is not None:
                mask = torch.cat([mask, mask.new_zeros(b, 1)], 1)
        return queries, key_pos, mask

    def forward(self, agents, agent_xy, map_elements, map_points, command, ego_status, agent_scores=None, map_scores=None) -> PlanningOutputs:
        """agents (B,Q,D); agent_xy (B,Q,2) normalised; map_elements (B,M,D); map_points (B,M,P,2)
        normalised; command (B,) int64; ego_status (B,5); agent_scores (B,Q) and map_scores (B,M)
        class probabilities in [0,1] (needed when ``planning_query_threshold`` > 0)."""
        b, q, m = agents.shape[0], agents.shape[1], map_elements.shape[1]
        ego = self.ego_query.weight[None].expand(b, -1, -1)
        ego_pos = self.pos(agents.new_full((b, 1, 2), 0.5))
        keys, key_pos, mask = self._keys(agents, self.pos(agent_xy), agent_scores, self.pos)
        ego_a, w_a = self.ego_agent(ego, keys, keys, ego_pos, key_pos, need_weights=True, key_padding_mask=mask)
        if self.map_keys == "nearest_point":
            ego_pos = self.map_pos(agents.new_full((b, 1, 2), 0.5))
            keys, key_pos, mask = self._keys(map_elements, self.map_pos(nearest_point(map_points)), map_scores, self.map_pos)
        else:
            keys, key_pos, mask = self._keys(map_elements, self.polyline(map_points), map_scores, self.pos)
        ego_m, w_m = self.ego_map(ego_a, keys, keys, ego_pos, key_pos, need_weights=True, key_padding_mask=mask)
        w_a, w_m = w_a[..., :q], w_m[..., :m]
        feats = [ego_a[:, 0], ego_m[:, 0]]
        if self.use_ego_status:
            feats.append(ego_status)
        offsets = self.head(torch.cat(feats, -1)).view(b, self.c, self.t, 2)
        plan_all = offsets.cumsum(dim=2)
        plan = plan_all[torch.arange(b, device=plan_all.device), command]
        return PlanningOutputs(plan_all, plan, ego_m[:, 0], w_a[:, 0], w_m[:, 0])
