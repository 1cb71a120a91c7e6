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
from causalvad.model.losses import Matched, motion_loss, planning_terms


def slot_matches(agent_rows: torch.Tensor) -> Matched:
    """agent_rows (B,Q) (the GT row of each slot, -1 empty) -> every filled slot matched to its own GT agent."""
    sample, slot = (agent_rows >= 0).nonzero(as_tuple=True)
    return Matched(sample, slot, agent_rows[sample, slot])


def privileged_loss(outputs, targets: Targets, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """Every weighted term by name, plus "total" (a scalar)."""
    terms = {}
    reg, mcls = motion_loss(outputs.motion_trajs_rel, outputs.motion_scores, slot_matches(outputs.agent_rows), targets, cfg)
    terms["motion_reg"], terms["motion_cls"] = cfg.motion_reg * reg, cfg.motion_cls * mcls
    terms.update(planning_terms(outputs, targets, cfg))
    terms["total"] = sum(terms.values())
    return terms
