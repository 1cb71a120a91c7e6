"""SparseDrive-I: planning refined over N stages (``sparse.plan_stages`` = N > 1).

The paper names SparseDrive-I without defining it; the definition chosen here:
  stage 1      the parallel planner (motion_planner.py): motion and the 3 x Ke planning
               candidates from the same agent / ego layers;
  stage s >= 2 every planning candidate query (B,C*Ke,D) carries its previous trajectory (an
               MLP of its T positions) and cross-attends to the agents *updated with their
               predicted motion*, A_s = A + MLP(the agent's K mode trajectories relative to it
               and their mode probabilities), passed through the agents_before_planning site
               (A'_s = IDM(A_s, Z_m) with SCIS), then to the selected map instances M''; an FFN;
               then a residual refinement of each candidate's positions and a new score.
So a candidate can see, stage after stage, whether its own path meets an agent's predicted path,
which the parallel planner sees only through the final collision-aware rescoring. Motion is
predicted once (stage 1); the stages refine planning only. Every stage's candidates are
supervised (sparse_loss, like the per-layer detection losses); selection runs on the last stage.
A stage's refinement head starts at zero, so a fresh SparseDrive-I plans as SparseDrive does.
"""

from __future__ import annotations

import torch
from torch import nn

from causalvad.model.deformable import FFN
from causalvad.model.sparse.motion_planner import score_head, traj_head
from causalvad.model.sparse.perception import encoder_mlp

TRAJ_SCALE_M = 10.0  # trajectories enter the encoders in units of 10 m


class PlanningStage(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d, k, t = cfg.embed_dim, cfg.num_modes, cfg.future_steps
        self.c, self.ke, self.t = cfg.num_commands, cfg.sparse.plan_modes, t
        self.use_ego_status = cfg.ego_status == "can_bus_planner"
        self.motion_enc = encoder_mlp(k * t * 2 + k, d)
        self.traj_enc = encoder_mlp(t * 2, d)
        self.agent_attn = nn.MultiheadAttention(d, cfg.num_heads, dropout=cfg.dropout, batch_first=True)
        self.map_attn = nn.MultiheadAttention(d, cfg.num_heads, dropout=cfg.dropout, batch_first=True)
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(3))
        self.drop = nn.Dropout(cfg.dropout)
        self.ffn = FFN(d, cfg.ffn_dim, cfg.dropout)
        plan_in = d + (cfg.ego_status_dim if self.use_ego_status else 0)
        self.delta = traj_head(plan_in, t * 2)
        self.score = score_head(plan_in)
        nn.init.zeros_(self.delta[-1].weight)
        nn.init.zeros_(self.delta[-1].bias)

    def forward(self, queries, plan_modes, agents, agent_pos, motion_rel, motion_scores, map_planning, map_pos, site, ego_status):
        """queries (B,C*Ke,D); plan_modes (B,C,Ke,T,2) m; agents, agent_pos (B,Q,D); motion_rel
        (B,Q,K,T,2) m; motion_scores (B,Q,K); map_planning, map_pos (B,Km,D); ego_status (B,5)
        -> (queries, plan_modes, scores (B,C,Ke), A'_s (B,Q,D))."""
        b, q = agents.shape[:2]
        motion = torch.cat([motion_rel.detach().reshape(b, q, -1) / TRAJ_SCALE_M, motion_scores.detach().softmax(-1)], -1)
        seen = site(agents + self.motion_enc(motion))
        x = queries + self.traj_enc(plan_modes.detach().reshape(b, self.c * self.ke, -1) / TRAJ_SCALE_M)
        x = self.norms[0](x + self.drop(self.agent_attn(x, seen + agent_pos, seen, need_weights=False)[0]))
        x = self.norms[1](x + self.drop(self.map_attn(x, map_planning + map_pos, map_planning, need_weights=False)[0]))
        x = self.norms[2](self.ffn(x))
        head_in = torch.cat([x, ego_status[:, None].expand(-1, x.shape[1], -1)], -1) if self.use_ego_status else x
        delta = self.delta(head_in).view(b, self.c, self.ke, self.t, 2)
        return x, plan_modes + delta, self.score(head_in).view(b, self.c, self.ke), seen


class IterativePlanner(nn.Module):
    """The N-1 refinement stages after the parallel planner."""

    def __init__(self, cfg):
        super().__init__()
        self.stages = nn.ModuleList(PlanningStage(cfg) for _ in range(cfg.sparse.plan_stages - 1))

    def forward(self, planner_out, map_planning, map_pos, site, ego_status):
        """planner_out: motion_planner.PlannerOutputs -> (plan_modes list, scores list, last A'), stage 1 first."""
        p = planner_out
        modes, scores, seen = [p.plan_modes], [p.plan_scores], p.agents_seen
        x = p.plan_queries
        for stage in self.stages:
            x, m, s, seen = stage(x, modes[-1], p.agents, p.agent_pos, p.motion_rel, p.motion_scores, map_planning, map_pos, site, ego_status)
            modes.append(m)
            scores.append(s)
        return modes, scores, seen
