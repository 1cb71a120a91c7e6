"""Build the planner a run config describes: VAD, with SCIS at its sites when asked."""

from __future__ import annotations

import torch

from causalvad.engine.run_config import RunConfig
from causalvad.scis.attach import attach_scis
from causalvad.scis.dictionary import ConfounderDictionary


def build_model(cfg: RunConfig, dictionary=None, load_backbone_weights: bool = True) -> torch.nn.Module:
    """VAD (or, with ``model.arch=sparsedrive``, SparseDrive: causalvad/model/sparse/) from ``cfg.model``; with ``cfg.scis.mode`` != none, PDM/IDM from ``dictionary`` at the sites.

    ``dictionary`` may be None for a SCIS model whose weights (dictionary buffers included) come
    from a checkpoint next: a zero dictionary of the configured sizes holds their place.
    ``load_backbone_weights`` False: a checkpoint's state dict follows, so ``model.backbone_weights``
    (the ImageNet file) is not read and need not exist (the architecture is the same).
    """
    if cfg.model.arch == "sparsedrive":
        from causalvad.model.sparse.model import SparseDrive as Planner  # heavy: scipy
    elif cfg.model.arch == "privileged":  # GT tokens, IDM only (causalvad/model/privileged.py)
        from causalvad.model.privileged import PrivilegedPlanner as Planner  # heavy: scipy
        from causalvad.model.privileged import check_scis  # heavy: scipy

        check_scis(cfg.scis)
    else:
        from causalvad.model.vad import VAD as Planner  # heavy: scipy

    model = Planner(cfg.model, load_backbone_weights=load_backbone_weights)
    if cfg.scis.mode != "none":
        if dictionary is None:
            k_o, k_m, k_a = cfg.scis.k
            width = model.embed_dim
            dictionary = ConfounderDictionary(
                Z_o=torch.zeros(k_o, width), Z_m=torch.zeros(k_m, width), Z_a=torch.zeros(k_a, width),
                algorithm=cfg.scis.algorithm, seed=cfg.scis.seed, checkpoint_hash="placeholder",
            )
        attach_scis(model, dictionary, cfg.scis)
    return model


def loss_function(cfg: RunConfig):
    """The training loss of ``cfg``'s planner, ``fn(outputs, targets) -> terms`` (with "total"):
    VAD's ``vad_loss``; for SparseDrive ``sparse_loss`` (vad_loss plus its planning candidates and
    ego status terms, causalvad/model/sparse/losses.py)."""
    if cfg.model.arch == "sparsedrive":
        from causalvad.model.sparse.losses import sparse_loss  # heavy: scipy

        return lambda outputs, targets: sparse_loss(outputs, targets, cfg.model)
    if cfg.model.arch == "privileged":
        from causalvad.model.privileged_loss import privileged_loss  # heavy: scipy

        return lambda outputs, targets: privileged_loss(outputs, targets, cfg.model.loss)
    from causalvad.model.losses import vad_loss  # heavy: scipy

    return lambda outputs, targets: vad_loss(outputs, targets, cfg.model.loss)


def parameter_groups(model: torch.nn.Module, lr: float, backbone_lr_mult: float, weight_decay: float) -> list[dict]:
    """AdamW groups: the image backbone at lr x backbone_lr_mult (VAD), everything else at lr."""
    backbone, rest = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (backbone if name.startswith("backbone.") else rest).append(p)
    groups = [{"params": rest, "lr": lr, "lr_mult": 1.0, "weight_decay": weight_decay}]
    if backbone:
        groups.append({"params": backbone, "lr": lr * backbone_lr_mult, "lr_mult": backbone_lr_mult, "weight_decay": weight_decay})
    return groups
