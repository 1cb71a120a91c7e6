"""Load a trained run and predict over a store split.

Predictions file (``causalvad predict --out PRED.npz``), arrays over N frames in store order:
  token (N,) str; plan (N,6,2) ego-frame positions (m) of the commanded head at 0.5 ... 3.0 s;
  plan_all (N,3,6,2) every command head; command (N,) int;
  det_boxes (N,Q,7) x, y, z, w, l, h, yaw; det_velocities (N,Q,2); det_scores (N,Q); det_labels (N,Q);
  map_polylines (N,M,20,2) m; map_scores (N,M); map_labels (N,M);
  motion_trajs (N,Q,6,6,2) positions (m) per mode; motion_scores (N,Q,6);
  ego_query (N,D); ego_agent_attention (N,Q); ego_map_attention (N,M);
  world_fingerprint () str, world_splits () str (JSON): the store predicted on (``data/fingerprint.py``).
Any planner can be scored from a file holding just ``token`` and ``plan``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from causalvad.atomic import atomic_path
from causalvad.data.batch import collate
from causalvad.data.dataset import sequential_batches
from causalvad.data.fingerprint import FIELD, SPLITS_FIELD, record_arrays
from causalvad.data.store import frame_count
from causalvad.engine.build import build_model
from causalvad.engine.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model_state,
)
from causalvad.engine.run_config import RunConfig, saved_run_config

REQUIRED_PREDICTION_FIELDS = ("token", "plan")


def config_from_checkpoint(state: dict) -> RunConfig:
    saved = state["config"]
    try:
        return saved_run_config(saved)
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


def scene_lanes(scene_starts: np.ndarray, lanes: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Spread the frames 0..N-1 (a scene begins where ``scene_starts`` (N,) is True, and at frame 0)
    over ``lanes`` parallel lanes, each running whole scenes one after another, in store order,
    each scene to the lane with the fewest frames so far. Returns one (lanes (k,), frames (k,))
    pair per step: the lanes with a frame at that step and which frame each runs. A temporal
    model then runs up to ``lanes`` scenes as one batch, every frame after its predecessor."""
    n = len(scene_starts)
    begins = np.flatnonzero(scene_starts)
    if n and (len(begins) == 0 or begins[0] != 0):
        begins = np.concatenate([[0], begins])
    ends = np.concatenate([begins[1:], [n]]).astype(int)
    queues: list[list[int]] = [[] for _ in range(max(1, lanes))]
    for begin, end in zip(begins, ends):
        min(queues, key=len).extend(range(int(begin), int(end)))
    steps = []
    for t in range(max((len(q) for q in queues), default=0)):
        active = [i for i, q in enumerate(queues) if t < len(q)]
        steps.append((np.array(active, dtype=np.int64), np.array([queues[i][t] for i in active], dtype=np.int64)))
    return steps


def _batches_in_order(store, batch_size: int, n: int):
    """(batch, frame indices, lanes) in store order: ``sequential_batches``, for a model without a previous frame."""
    for begin, batch in zip(range(0, n, batch_size), sequential_batches(store, batch_size, limit=n)):
        yield batch, np.arange(begin, begin + len(batch)), None


def _batches_by_lane(store, lanes: int, n: int):
    """(batch, frame indices, lanes) with each lane's frames in scene order (``scene_lanes``); the
    first frame of each scene is marked ``scene_start``, so it never reads its lane's previous BEV."""
    starts = store.scene_starts()[:n].copy()
    if n:
        starts[0] = True
    for lane_ids, frames in scene_lanes(starts, lanes):
        yield collate([store[int(i)] for i in frames], scene_start=starts[frames].tolist()), frames, lane_ids


@torch.no_grad()
def predict(model, store, batch_size: int = 8, limit: int = 0, progress: bool = True, input_transform=None) -> dict:
    """Run ``model`` over ``store``; arrays in store order. A temporal model receives the previous
    frame's BEV within a scene: it runs ``batch_size`` scenes side by side (``scene_lanes``), each
    frame after its predecessor, and a scene's first frame starts afresh (as at batch size 1, up to
    float rounding). ``input_transform(inputs) -> inputs`` perturbs what the model reads (the
    robustness suites)."""
    from causalvad.model.vad import decode  # heavy: scipy

    temporal = _uses_previous_bev(model)
    device = next(model.parameters()).device
    n = frame_count(store, limit)
    out: dict[str, list] = {}
    order: list[np.ndarray] = []
    lane_bev = None  # (lanes, ...) each lane's last BEV (a temporal model)
    bar = tqdm(total=n, desc=f"predict {store.split}", disable=not progress, dynamic_ncols=True)
    batches = _batches_by_lane(store, batch_size, n) if temporal else _batches_in_order(store, batch_size, n)
    for batch, frames, lanes in batches:
        inputs = batch.inputs.to(device)
        if input_transform is not None:
            inputs = input_transform(inputs)
        prev_bev = None
        if temporal and lane_bev is not None and not bool(inputs.scene_start.all()):
            prev_bev = lane_bev[torch.as_tensor(lanes, device=device)]
        outputs = model(inputs, prev_bev=prev_bev)
        if temporal:
            if lane_bev is None:
                lane_bev = outputs.bev.new_zeros(batch_size, *outputs.bev.shape[1:])
            lane_bev[torch.as_tensor(lanes, device=device)] = outputs.bev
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
        order.append(frames)
        bar.update(len(batch))
    bar.close()
    arrays = {k: np.concatenate(v, axis=0) for k, v in out.items()}
    if not temporal or not order:  # batches in store order already
        return arrays
    back = np.argsort(np.concatenate(order), kind="stable")  # lanes interleave scenes: back to store order
    return {k: v[back] for k, v in arrays.items()}


def save_predictions(path, predictions: dict, world: dict | None = None) -> None:
    """Write ``predictions`` to ``path`` (.npz), with ``world`` (``world_record`` of the store
    predicted on) as the arrays world_fingerprint and world_splits, so ``evaluate`` can check it."""
    arrays = {k: v for k, v in predictions.items() if k not in (FIELD, SPLITS_FIELD)}
    if world is not None:
        arrays.update(record_arrays(world))
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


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
