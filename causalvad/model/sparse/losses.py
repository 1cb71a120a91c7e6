"""``sparse_loss``: VAD's loss, unchanged, plus what SparseDrive's planner adds.

``vad_loss`` (causalvad/model/losses.py) runs as it does for VAD on the SparseOutputs' VAD fields:
per-layer detection and map losses (each layer of refined anchors matched on its own), motion,
and the planning terms on ``plan_all`` (the candidate the hierarchical selection chose per command:
imitation and the three constraint losses push the trajectory the car would drive). Added:
  plan_mode_reg  every planning stage: of the commanded command's Ke candidates, the one closest
                 to the GT (mean L2 over valid steps) imitates it (``planning_imitation``,
                 offsets or positions per ``trajectory_target``), weight ``plan_imitation``;
  plan_mode_cls  every stage: focal loss over the 3 x Ke candidate scores, target that closest
                 candidate of the commanded command, divided by the batch, ``sparse.plan_cls_weight``;
  ego_status     L1 between the status predicted from the ego feature and the measured one (B,5),
                 mean over entries, ``sparse.ego_status_weight`` (SparseDrive's status loss).
"""

from __future__ import annotations

import torch

from causalvad.data.batch import Targets
from causalvad.model.config import ModelConfig
from causalvad.model.losses import planning_imitation, sigmoid_focal_sum, vad_loss


def closest_candidate(candidates: torch.Tensor, ego_future: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """candidates (B,Ke,T,2), ego_future (B,T,2), mask (B,T) -> (B,) the candidate with the smallest mean L2 over valid steps."""
    m = mask.to(candidates.dtype)[:, None]
    dist = torch.linalg.norm(candidates - ego_future[:, None], dim=-1)
    return ((dist * m).sum(-1) / m.sum(-1).clamp(min=1.0)).detach().argmin(-1)


def sparse_loss(outputs, targets: Targets, cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """Every weighted term by name, plus "total"; ``cfg`` is the whole ModelConfig (loss and sparse sections)."""
    terms = vad_loss(outputs, targets, cfg.loss)
    total = terms.pop("total")
    lc, sp = cfg.loss, cfg.sparse
    mask = targets.ego_future_mask.to(outputs.plan.device)
    b = outputs.plan.shape[0]
    rows = torch.arange(b, device=outputs.plan.device)
    reg = cls = outputs.plan.new_zeros(())
    for modes, scores in zip(outputs.plan_modes, outputs.plan_mode_scores):
        commanded = modes[rows, outputs.command]  # (B,Ke,T,2)
        best = closest_candidate(commanded, targets.ego_future, mask)
        reg = reg + planning_imitation(commanded[rows, best], targets.ego_future, mask, lc.trajectory_target, targets.plan_weight)
        target = torch.zeros_like(scores)
        target[rows, outputs.command, best] = 1.0
        cls = cls + sigmoid_focal_sum(scores, target, lc.focal_alpha, lc.focal_gamma) / max(b, 1)
    terms["plan_mode_reg"] = lc.plan_imitation * reg
    terms["plan_mode_cls"] = sp.plan_cls_weight * cls
    terms["ego_status"] = sp.ego_status_weight * (outputs.ego_status_pred - outputs.ego_status_target).abs().mean()
    terms["total"] = total + terms["plan_mode_reg"] + terms["plan_mode_cls"] + terms["ego_status"]
    return terms
