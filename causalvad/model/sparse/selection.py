"""SparseDrive's hierarchical planning selection, in the VAD output contract.

1. Command: the driving command picks its ``plan_modes`` candidates (the contract's ``plan_all``
   keeps one trajectory per command, so this step runs for every command and ``plan`` is the
   commanded row, exactly as VAD's command heads).
2. Collision-aware rescoring: a candidate whose ego box overlaps, at any step, the box of an agent
   detected with score >= ``threshold`` at that agent's most likely predicted position loses
   (its score drops by 1e4, so it is chosen only when every candidate collides); the best
   remaining score wins.
Boxes: the ego's is VAD_SPEC's (1.85 x 4.084 m, centre 0.5 m ahead of the position, axis-aligned);
an agent's is its detected box turned to axis-aligned half extents (|l/2 cos| + |w/2 sin|, ...).
No gradient flows through the choice; it flows into the chosen trajectory.
"""

from __future__ import annotations

import torch

from causalvad.model.sparse.motion_planner import EGO_CENTRE_Y_M, EGO_SIZE_M

COLLISION_PENALTY = 1e4


def agent_half_extents(code: torch.Tensor) -> torch.Tensor:
    """Box codes (...,10) -> axis-aligned half extents (...,2) in metres."""
    w, l = code[..., 2].clamp(-3, 4).exp(), code[..., 3].clamp(-3, 4).exp()
    norm = torch.sqrt(code[..., 6] ** 2 + code[..., 7] ** 2).clamp(min=1e-6)
    c, s = (code[..., 7] / norm).abs(), (code[..., 6] / norm).abs()
    return torch.stack([0.5 * l * c + 0.5 * w * s, 0.5 * l * s + 0.5 * w * c], -1)


@torch.no_grad()
def collisions(plan_modes: torch.Tensor, agent_trajs: torch.Tensor, agent_boxes: torch.Tensor, agent_ok: torch.Tensor) -> torch.Tensor:
    """plan_modes (B,C,Ke,T,2); agent_trajs (B,Q,T,2) positions (m); agent_boxes (B,Q,10); agent_ok
    (B,Q) bool -> (B,C,Ke) bool: the candidate overlaps some counted agent at some step."""
    ego = plan_modes + plan_modes.new_tensor([0.0, EGO_CENTRE_Y_M])
    gap = (ego[:, :, :, None] - agent_trajs[:, None, None]).abs()  # (B,C,Ke,Q,T,2)
    reach = agent_half_extents(agent_boxes) + agent_boxes.new_tensor([EGO_SIZE_M[0] / 2, EGO_SIZE_M[1] / 2])  # (B,Q,2)
    hit = (gap < reach[:, None, None, :, None]).all(-1).any(-1)  # (B,C,Ke,Q)
    return (hit & agent_ok[:, None, None]).any(-1)


@torch.no_grad()
def choose(scores: torch.Tensor, collide: torch.Tensor) -> torch.Tensor:
    """scores (B,C,Ke) logits, collide (B,C,Ke) -> chosen mode (B,C) int64."""
    return (scores - COLLISION_PENALTY * collide.to(scores.dtype)).argmax(-1)


def hierarchical_select(plan_modes, plan_scores, agent_trajs, agent_boxes, agent_scores, threshold: float):
    """-> plan_all (B,C,T,2) (the chosen candidate of every command) and the choice (B,C)."""
    collide = collisions(plan_modes.detach(), agent_trajs.detach(), agent_boxes.detach(), agent_scores >= threshold)
    idx = choose(plan_scores.detach(), collide)
    b, c, ke, t, _ = plan_modes.shape
    plan_all = plan_modes.gather(2, idx[:, :, None, None, None].expand(b, c, 1, t, 2)).squeeze(2)
    return plan_all, idx
