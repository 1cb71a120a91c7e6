"""Ego-status dropout: the heuristic de-confounder of BEV-Planner / AD-MLP-style studies.

During training, each sample's ego-motion signals are zeroed with probability ``p``, so the
planner cannot always lean on its own speed; at test time nothing is dropped. The paper argues
against such heuristics but never measures them; the audit does (``train.ego_dropout=p``).

What is zeroed for a dropped sample (B = batch size):
  ego_status (B,5): vx, vy, ax, ay, yaw rate: all of it;
  can_bus (B,18): the motion entries: [0:3] translation since the previous key frame (the speed
    times 0.5 s), [7:10] acceleration, [10:13] rotation rate, [13:16] velocity, [17] yaw change.
    The orientation entries ([3:7] quaternion, [16] yaw) are the pose, not the status: kept.
The ego history is not touched: VAD never reads it.

The mask is drawn from a ``torch.Generator`` seeded by (train seed, step), so a resumed run
drops exactly the samples an uninterrupted one would have.
"""

from __future__ import annotations

import torch

from causalvad.data.batch import Inputs

CAN_BUS_MOTION = [0, 1, 2, 7, 8, 9, 10, 11, 12, 13, 14, 15, 17]


def drop_ego_status(inputs: Inputs, dropped: torch.Tensor) -> Inputs:
    """``inputs`` with the ego-motion signals of the samples where ``dropped`` (B,) bool is True zeroed."""
    if dropped.shape != (len(inputs.command),):
        raise ValueError(f"dropped mask has shape {tuple(dropped.shape)}, expected ({len(inputs.command)},)")
    keep = (~dropped).to(inputs.ego_status.dtype)[:, None]
    can_keep = torch.ones_like(inputs.can_bus)
    can_keep[:, CAN_BUS_MOTION] = keep.to(inputs.can_bus.dtype)
    return inputs.replace(ego_status=inputs.ego_status * keep, can_bus=inputs.can_bus * can_keep)


def ego_dropout_mask(batch_size: int, p: float, seed: int, step: int) -> torch.Tensor:
    """(batch_size,) bool: which samples of optimiser step ``step`` lose their ego status."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"train.ego_dropout is {p!r}; expected a probability in [0, 1]")
    generator = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step))
    return torch.rand(batch_size, generator=generator) < p
