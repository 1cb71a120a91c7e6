"""Batches: what the planner may see (``Inputs``) kept apart from what it is scored on (``Targets``).

Variable-length sets (objects, map elements) are padded to the largest in the batch and carry
a boolean validity mask, so losses and metrics can be written batched.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from causalvad.data.sample import DrivingSample
from causalvad.geometry import FUTURE_STEPS, MAP_POINTS


def _map_tensors(obj, fn):
    values = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, torch.Tensor):
            value = fn(value)
        elif isinstance(value, PrivilegedView):  # a nested view moves with its Inputs
            value = _map_tensors(value, fn)
        values[f.name] = value
    return type(obj)(**values)


@dataclass
class PrivilegedView:
    """Ground truth at t=0 that only a privileged planner reads (``model.arch=privileged``,
    causalvad/model/privileged.py); VAD and SparseDrive never look at it. Nothing of the future.

    boxes (B,N,7), velocities (B,N,2), labels (B,N) int64 (-1 padding), box_mask (B,N) bool,
    map_polylines (B,M,20,2) m, map_labels (B,M) int64, map_mask (B,M) bool (the same tensors as
    the batch's Targets: no copy); agent_history (B,N,H,2) m, ego frame at t=0, each agent's
    positions at t = -0.5 H ... -0.5 s, or None when the samples carry no agent past.
    """

    boxes: torch.Tensor
    velocities: torch.Tensor
    labels: torch.Tensor
    box_mask: torch.Tensor
    map_polylines: torch.Tensor
    map_labels: torch.Tensor
    map_mask: torch.Tensor
    agent_history: torch.Tensor | None = None


@dataclass
class Inputs:
    """Everything a planner may read. B = batch size.

    raster (B,C,H,W) float32 or None; images (B,6,3,H,W) uint8 or None;
    intrinsics (B,6,3,3), cam2ego (B,6,4,4) or None; ego_status (B,5): vx, vy (m/s),
    ax, ay (m/s^2), yaw rate (rad/s); can_bus (B,18) (see DrivingSample); ego_history (B,4,2) m;
    command (B,) int64 (0 right, 1 left, 2 straight); ego_pose (B,3) global x, y (m), yaw (rad);
    scene_start (B,) bool: no earlier key frame of the same scene precedes this one in the batch
    stream (a temporal model must not use a previous BEV there); privileged: the present GT a
    privileged planner reads (``PrivilegedView``; ``collate`` always fills it, VAD ignores it).
    """

    ego_status: torch.Tensor
    can_bus: torch.Tensor
    ego_history: torch.Tensor
    command: torch.Tensor
    ego_pose: torch.Tensor
    scene_start: torch.Tensor
    raster: torch.Tensor | None = None
    images: torch.Tensor | None = None
    intrinsics: torch.Tensor | None = None
    cam2ego: torch.Tensor | None = None
    privileged: PrivilegedView | None = None  # GT for a privileged planner only (``PrivilegedView``)

    def to(self, device) -> "Inputs":
        return _map_tensors(self, lambda t: t.to(device))

    def replace(self, **changes) -> "Inputs":
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return Inputs(**values)


@dataclass
class Targets:
    """Ground truth, padded. N = most objects in the batch, M = most map elements.

    boxes (B,N,7) x, y, z, w, l, h, yaw; velocities (B,N,2); labels (B,N) int64 (-1 padding);
    box_mask (B,N) bool; agent_future (B,N,6,2); agent_future_yaw (B,N,6); agent_future_mask
    (B,N,6) bool; map_polylines (B,M,20,2); map_labels (B,M) int64 (-1 padding); map_mask (B,M)
    bool; ego_future (B,6,2); ego_future_mask (B,6) bool; plan_weight (B,) float or None (the
    imitation weight of each frame, set by training with ``train.keyframe_weight``; None = 1).
    """

    boxes: torch.Tensor
    velocities: torch.Tensor
    labels: torch.Tensor
    box_mask: torch.Tensor
    agent_future: torch.Tensor
    agent_future_yaw: torch.Tensor
    agent_future_mask: torch.Tensor
    map_polylines: torch.Tensor
    map_labels: torch.Tensor
    map_mask: torch.Tensor
    ego_future: torch.Tensor
    ego_future_mask: torch.Tensor
    plan_weight: torch.Tensor | None = None  # (B,) imitation weight per frame (train.keyframe_weight); None = 1

    def to(self, device) -> "Targets":
        return _map_tensors(self, lambda t: t.to(device))


@dataclass
class Batch:
    tokens: list[str]
    scenes: list[str]
    inputs: Inputs
    targets: Targets
    contexts: list[dict]

    def to(self, device) -> "Batch":
        return Batch(self.tokens, self.scenes, self.inputs.to(device), self.targets.to(device), self.contexts)

    def __len__(self) -> int:
        return len(self.tokens)


def _pad(arrays: list[np.ndarray], tail: tuple[int, ...], fill, dtype) -> np.ndarray:
    longest = max([len(a) for a in arrays] + [1])  # at least one slot, so shapes never hold a 0
    out = np.full((len(arrays), longest, *tail), fill, dtype=dtype)
    for i, a in enumerate(arrays):
        if len(a):
            out[i, : len(a)] = a
    return out


def _stack_optional(samples: list[DrivingSample], name: str) -> torch.Tensor | None:
    values = [getattr(s, name) for s in samples]
    present = [v is not None for v in values]
    if not any(present):
        return None
    if not all(present):
        raise ValueError(f"batch mixes samples with and without {name!r}; every sample of a store must carry the same sensors")
    return torch.from_numpy(np.stack(values))


def collate(samples: list[DrivingSample], scene_start: list[bool] | None = None) -> Batch:
    """Stack samples into a ``Batch``. ``scene_start`` defaults to all True (shuffled training)."""
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    f32 = np.float32
    n_lengths = [len(s.boxes) for s in samples]
    inputs = Inputs(
        ego_status=torch.from_numpy(np.stack([s.ego_status for s in samples]).astype(f32)),
        can_bus=torch.from_numpy(np.stack([s.can_bus for s in samples]).astype(f32)),
        ego_history=torch.from_numpy(np.stack([s.ego_history for s in samples]).astype(f32)),
        command=torch.tensor([s.command for s in samples], dtype=torch.int64),
        ego_pose=torch.from_numpy(np.stack([s.ego_pose for s in samples]).astype(np.float64)),
        scene_start=torch.tensor(scene_start if scene_start is not None else [True] * len(samples), dtype=torch.bool),
        raster=_stack_optional(samples, "raster"),
        images=_stack_optional(samples, "images"),
        intrinsics=None,
        cam2ego=None,
    )
    if inputs.images is not None:
        inputs.intrinsics = torch.from_numpy(np.stack([s.intrinsics for s in samples]).astype(f32))
        inputs.cam2ego = torch.from_numpy(np.stack([s.cam2ego for s in samples]).astype(f32))
    if inputs.raster is not None:
        inputs.raster = inputs.raster.float()
    box_mask = _pad([np.ones(n, bool) for n in n_lengths], (), False, bool)
    map_mask = _pad([np.ones(len(s.map_labels), bool) for s in samples], (), False, bool)
    targets = Targets(
        boxes=torch.from_numpy(_pad([s.boxes for s in samples], (7,), 0.0, f32)),
        velocities=torch.from_numpy(_pad([s.velocities for s in samples], (2,), 0.0, f32)),
        labels=torch.from_numpy(_pad([s.labels for s in samples], (), -1, np.int64)),
        box_mask=torch.from_numpy(box_mask),
        agent_future=torch.from_numpy(_pad([s.agent_future for s in samples], (FUTURE_STEPS, 2), 0.0, f32)),
        agent_future_yaw=torch.from_numpy(_pad([s.agent_future_yaw for s in samples], (FUTURE_STEPS,), 0.0, f32)),
        agent_future_mask=torch.from_numpy(_pad([s.agent_future_mask for s in samples], (FUTURE_STEPS,), False, bool)),
        map_polylines=torch.from_numpy(_pad([s.map_polylines for s in samples], (MAP_POINTS, 2), 0.0, f32)),
        map_labels=torch.from_numpy(_pad([s.map_labels for s in samples], (), -1, np.int64)),
        map_mask=torch.from_numpy(map_mask),
        ego_future=torch.from_numpy(np.stack([s.ego_future for s in samples]).astype(f32)),
        ego_future_mask=torch.from_numpy(np.stack([s.ego_future_mask for s in samples])),
    )
    history = [s.agent_history for s in samples]  # optional (N,4,2) per sample (DrivingSample)
    inputs.privileged = PrivilegedView(
        boxes=targets.boxes, velocities=targets.velocities, labels=targets.labels, box_mask=targets.box_mask,
        map_polylines=targets.map_polylines, map_labels=targets.map_labels, map_mask=targets.map_mask,
        agent_history=torch.from_numpy(_pad(history, history[0].shape[1:], 0.0, f32))
        if all(h is not None for h in history) else None,
    )
    return Batch(
        tokens=[s.token for s in samples],
        scenes=[s.scene for s in samples],
        inputs=inputs,
        targets=targets,
        contexts=[s.context for s in samples],
    )
