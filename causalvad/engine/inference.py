"""Load a trained run and predict over a store split.

Predictions file (``causalvad predict --out PRED.npz``), arrays over N frames in store order:
  token (N,) str; plan (N,6,2) ego-frame positions (m) of the commanded head at 0.5 ... 3.0 s;
  plan_all (N,3,6,2) every command head; command (N,) int;
  det_boxes (N,Q,7) x, y, z, w, l, h, yaw; det_velocities (N,Q,2); det_scores (N,Q); det_labels (N,Q);
  map_polylines (N,M,20,2) m; map_scores (N,M); map_labels (N,M);
  motion_trajs (N,Q,6,6,2) positions (m) per mode; motion_scores (N,Q,6);
  ego_query (N,D); ego_agent_attention (N,Q); ego_map_attention (N,M).
Any planner can be scored from a file holding just ``token`` and ``plan``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from causalvad.atomic import atomic_path
from causalvad.config import RunConfig, from_dict, run_preset
from causalvad.data.dataset import sequential_batches
from causalvad.engine.build import build_model
from causalvad.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model_state,
)

REQUIRED_PREDICTION_FIELDS = ("token", "plan")


def config_from_checkpoint(state: dict) -> RunConfig:
    saved = state["config"]
    try:
        return from_dict(RunConfig, saved, base=run_preset(saved.get("preset", "nano")))
    except ValueError as e:
        raise CheckpointError(f"checkpoint {state.get('path')}: its field 'config' does not fit this version: {e}") from None


def load_trained(checkpoint, device: str = "cpu"):
    """(model in eval mode, its RunConfig, the checkpoint dict) from a run folder or .pt file."""
    state = load_checkpoint(checkpoint)
    cfg = config_from_checkpoint(state)
    model = build_model(cfg, load_backbone_weights=False)  # the checkpoint holds the backbone too
    load_model_state(model, state["model"], state["path"])
    model.to(device).eval()
    return model, cfg, state


def _uses_previous_bev(model) -> bool:
    return bool(getattr(model, "temporal", False))


@torch.no_grad()
def predict(model, store, batch_size: int = 8, limit: int = 0, progress: bool = True, input_transform=None) -> dict:
    """Run ``model`` over ``store`` in order. A temporal model runs one frame at a time and
    receives the previous frame's BEV within a scene. ``input_transform(inputs) -> inputs``
    perturbs what the model reads (the robustness suites)."""
    from tqdm import tqdm

    from causalvad.model.vad import decode

    temporal = _uses_previous_bev(model)
    device = next(model.parameters()).device
    n = min(len(store), limit) if limit > 0 else len(store)
    out: dict[str, list] = {}
    prev_bev = None
    bar = tqdm(total=n, desc=f"predict {store.split}", disable=not progress, dynamic_ncols=True)
    for batch in sequential_batches(store, 1 if temporal else batch_size, limit=n):
        inputs = batch.inputs.to(device)
        if input_transform is not None:
            inputs = input_transform(inputs)
        use_prev = temporal and prev_bev is not None and not bool(inputs.scene_start[0])
        outputs = model(inputs, prev_bev=prev_bev if use_prev else None)
        prev_bev = outputs.bev if temporal else None
        pred = decode(outputs)
        fields = {
            "plan": outputs.plan, "plan_all": outputs.plan_all, "command": inputs.command,
            "det_boxes": pred.det_boxes, "det_velocities": pred.det_velocities, "det_scores": pred.det_scores,
            "det_labels": pred.det_labels, "map_polylines": pred.map_polylines, "map_scores": pred.map_scores,
            "map_labels": pred.map_labels, "motion_trajs": pred.motion_trajs, "motion_scores": pred.motion_scores,
            "ego_query": outputs.ego_query, "ego_agent_attention": outputs.ego_agent_attention,
            "ego_map_attention": outputs.ego_map_attention,
        }
        for name, value in fields.items():
            out.setdefault(name, []).append(value.detach().float().cpu().numpy() if value.is_floating_point() else value.cpu().numpy())
        out.setdefault("token", []).append(np.array(batch.tokens, dtype=np.str_))
        bar.update(len(batch))
    bar.close()
    return {k: np.concatenate(v, axis=0) for k, v in out.items()}


def save_predictions(path, predictions: dict) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **predictions)


def load_predictions(path) -> dict:
    """Read a predictions file and check the fields every metric needs."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"predictions file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as npz:
            preds = {k: npz[k] for k in npz.files}
    except Exception as e:  # zip, header or dtype errors all mean the same to the user
        raise ValueError(f"predictions file {path} cannot be read as .npz: {e}") from None
    for name in REQUIRED_PREDICTION_FIELDS:
        if name not in preds:
            raise ValueError(f"predictions file {path} lacks array {name!r}; expected token (N,) and plan (N,6,2)")
    plan = preds["plan"]
    if plan.ndim != 3 or plan.shape[1:] != (6, 2) or len(plan) != len(preds["token"]):
        raise ValueError(f"predictions file {path}: array 'plan' has shape {plan.shape}, expected ({len(preds['token'])}, 6, 2)")
    if not np.all(np.isfinite(plan)):
        raise ValueError(f"predictions file {path}: array 'plan' holds NaN or inf")
    return preds
