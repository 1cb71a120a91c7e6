"""``privileged_loss``: VAD's planning losses (and its motion loss) for the privileged planner.

The planner's perception is the ground truth, so VAD's detection and map terms would be constants;
they are left out. What remains is ``vad_loss``'s planning and motion part, term for term, with
the same ``LossConfig`` weights and normalisation (causalvad/model/losses.py):
  plan_imitation   L1 of the plan (all heads weighted by the command one-hot, VAD's default, or
                   the commanded head: ``plan_l1_norm``), on offsets or positions (``trajectory_target``)
  plan_boundary, plan_collision, plan_lane_dir   VAD's three constraint losses; they read the GT map
                   and the GT vehicles (score 1) through ``constraint_inputs``, and the agents'
                   futures from the planner's own motion head
  motion_reg, motion_cls   VAD's motion loss, each agent slot matched to the GT agent it holds
                   (``outputs.agent_rows``: the token *is* that agent, no Hungarian matching)
"""

from __future__ import annotations

import torch

from causalvad.data.batch import Targets
from causalvad.model.config import LossConfig
from causalvad.model.losses import (
    BOUNDARY,
    DIVIDER,
    Matched,
    constraint_inputs,
    ego_agent_collision_loss,
    ego_boundary_loss,
    ego_lane_direction_loss,
    motion_loss,
    planning_imitation,
    planning_imitation_all_heads,
)


def slot_matches(agent_rows: torch.Tensor) -> Matched:
    """agent_rows (B,Q) (the GT row of each slot, -1 empty) -> every filled slot matched to its own GT agent."""
    sample, slot = (agent_rows >= 0).nonzero(as_tuple=True)
    return Matched(sample, slot, agent_rows[sample, slot])


def privileged_loss(outputs, targets: Targets, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """Every weighted term by name, plus "total" (a scalar)."""
    dev = outputs.plan.device
    terms = {}
    reg, mcls = motion_loss(outputs.motion_trajs_rel, outputs.motion_scores, slot_matches(outputs.agent_rows), targets, cfg)
    terms["motion_reg"], terms["motion_cls"] = cfg.motion_reg * reg, cfg.motion_cls * mcls
    mask = targets.ego_future_mask.to(dev)
    plan = outputs.plan
    if cfg.plan_l1_norm == "all_heads":
        imitation = planning_imitation_all_heads(outputs.plan_all, targets.ego_future, mask, outputs.command, cfg.trajectory_target)
    else:
        imitation = planning_imitation(plan, targets.ego_future, mask, cfg.trajectory_target)
    terms["plan_imitation"] = cfg.plan_imitation * imitation
    c = constraint_inputs(outputs, cfg)
    terms["plan_boundary"] = cfg.plan_boundary * ego_boundary_loss(plan, c["map_m"], c["map_prob"][..., BOUNDARY], mask, cfg.constraint_score_threshold, cfg.boundary_margin_m, cfg.boundary_crossing_rule)
    terms["plan_collision"] = cfg.plan_collision * ego_agent_collision_loss(plan, c["agent_traj"], c["vehicle"], mask, cfg.collision_radius_m, cfg.collision_x_m, cfg.collision_y_m)
    terms["plan_lane_dir"] = cfg.plan_lane_dir * ego_lane_direction_loss(plan, c["map_m"], c["map_prob"][..., DIVIDER], mask, cfg.constraint_score_threshold, cfg.lane_radius_m)
    terms["total"] = sum(terms.values())
    return terms
