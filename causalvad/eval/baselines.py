"""Ego-status-only planners, the shortcut baselines every table is read against.

One interface (navsim's "features in, trajectory out"): ``planner.plan(inputs: Inputs) ->
Tensor (B,6,2)`` future ego positions (ego frame, m) at t = 0.5 ... 3.0 s.

* ``ConstantVelocity``: straight on at the current velocity, ``p_k = v * 0.5 s * k`` with
  ``v = ego_status[:, 0:2]`` (vx, vy in the ego frame).
* ``EgoMLP``: an AD-MLP-style shortcut: an MLP over the ego status (5), the past positions
  (4 x 2) and the one-hot command (3), 16 features standardised with the training set's mean and
  std, hidden layers of ``EgoMLPConfig.hidden`` with ReLU, 12 outputs = 6 positions (predicted
  in units of the training targets' per-coordinate mean and std, for fast fitting). It never
  sees the sensors: whatever it reaches, the ego status alone explains.
  ``train_ego_mlp`` fits it with the L1 loss on the future positions, masked by
  ``ego_future_mask`` (VAD's planning imitation loss), AdamW, full data each epoch in shuffled
  mini-batches. ``save_ego_mlp`` / ``load_ego_mlp`` keep the weights, the normalisation and the
  config in one ``torch.save`` file read back with ``weights_only=True``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from causalvad.atomic import atomic_path
from causalvad.data.batch import Inputs, collate
from causalvad.data.sample import DrivingSample
from causalvad.geometry import FUTURE_STEPS, HISTORY_STEPS, STEP_S

NUM_FEATURES = 5 + 2 * HISTORY_STEPS + 3


class ConstantVelocity:
    """Straight on at the current ego velocity."""

    name = "constant-velocity"

    def plan(self, inputs: Inputs) -> torch.Tensor:
        v = inputs.ego_status[:, 0:2].float()
        t = torch.arange(1, FUTURE_STEPS + 1, dtype=v.dtype, device=v.device) * STEP_S
        return v[:, None, :] * t[None, :, None]

    __call__ = plan


@dataclass
class EgoMLPConfig:
    hidden: tuple = (256, 256)   # hidden layer widths
    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.01
    seed: int = 0


def ego_features(ego_status: torch.Tensor, ego_history: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    """(B,5), (B,4,2), (B,) -> (B,16): status, flattened history, one-hot command [right, left, straight]."""
    one_hot = nn.functional.one_hot(command.long(), 3).to(ego_status.dtype)
    return torch.cat([ego_status, ego_history.reshape(len(ego_history), -1), one_hot], dim=1)


class EgoMLP(nn.Module):
    name = "ego-mlp"

    def __init__(self, config: EgoMLPConfig | None = None):
        super().__init__()
        self.config = config or EgoMLPConfig()
        layers, width = [], NUM_FEATURES
        for h in self.config.hidden:
            layers += [nn.Linear(width, int(h)), nn.ReLU()]
            width = int(h)
        layers.append(nn.Linear(width, FUTURE_STEPS * 2))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("feature_mean", torch.zeros(NUM_FEATURES))
        self.register_buffer("feature_std", torch.ones(NUM_FEATURES))
        self.register_buffer("target_mean", torch.zeros(FUTURE_STEPS * 2))
        self.register_buffer("target_std", torch.ones(FUTURE_STEPS * 2))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features (B,16) -> positions (B,6,2)."""
        x = (features - self.feature_mean) / self.feature_std
        return (self.mlp(x) * self.target_std + self.target_mean).view(-1, FUTURE_STEPS, 2)

    @torch.no_grad()
    def plan(self, inputs: Inputs) -> torch.Tensor:
        p = next(self.parameters())
        feats = ego_features(inputs.ego_status.to(p), inputs.ego_history.to(p), inputs.command.to(p.device))
        return self(feats)


def _arrays(samples: Sequence[DrivingSample]):
    """One pass over the samples (a Store loads its shards once) -> features (F,16), future (F,6,2), mask (F,6)."""
    status, history, command, future, mask = [], [], [], [], []
    for s in samples:
        status.append(s.ego_status)
        history.append(s.ego_history)
        command.append(int(s.command))
        future.append(s.ego_future)
        mask.append(s.ego_future_mask)
    as_tensor = lambda rows: torch.from_numpy(np.stack(rows).astype(np.float32))  # noqa: E731
    feats = ego_features(as_tensor(status), as_tensor(history), torch.tensor(command, dtype=torch.int64))
    return feats, as_tensor(future), as_tensor(mask)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean absolute error (m) over the valid steps: pred, target (B,6,2), mask (B,6)."""
    weights = mask[..., None].expand_as(pred)
    return ((pred - target).abs() * weights).sum() / weights.sum().clamp_min(1.0)


def train_ego_mlp(samples: Sequence[DrivingSample], epochs: int | None = None, seed: int | None = None,
                  config: EgoMLPConfig | None = None, progress: bool = False) -> EgoMLP:
    """Fit an EgoMLP on ``samples`` (a list or a Store); ``model.train_losses`` holds the mean loss per epoch."""
    cfg = config or EgoMLPConfig()
    cfg = dataclasses.replace(cfg, **{k: v for k, v in (("epochs", epochs), ("seed", seed)) if v is not None})
    if len(samples) == 0:
        raise ValueError("train_ego_mlp: no training samples")
    torch.manual_seed(cfg.seed)
    feats, future, mask = _arrays(samples)
    model = EgoMLP(cfg)
    model.feature_mean.copy_(feats.mean(0))
    # A feature constant in training (a command never seen, a zero lateral speed) keeps unit scale:
    # dividing by a clamped tiny std would blow up the first test sample where it differs.
    std = feats.std(0, unbiased=False)
    model.feature_std.copy_(torch.where(std < 1e-3, torch.ones_like(std), std))
    flat = future.reshape(len(future), -1)
    weights = mask.repeat_interleave(2, dim=1)
    count = weights.sum(0).clamp_min(1.0)
    target_mean = (flat * weights).sum(0) / count
    model.target_mean.copy_(target_mean)
    model.target_std.copy_((((flat - target_mean) ** 2 * weights).sum(0) / count).sqrt().clamp_min(1e-2))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    losses = []
    epochs_iter = range(cfg.epochs)
    if progress:
        epochs_iter = tqdm(epochs_iter, desc="ego-mlp", unit="epoch")
    model.train()
    for _ in epochs_iter:
        order = torch.randperm(len(feats), generator=gen)
        total, count = 0.0, 0
        for start in range(0, len(order), cfg.batch_size):
            idx = order[start:start + cfg.batch_size]
            loss = masked_l1(model(feats[idx]), future[idx], mask[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        losses.append(total / count)
    model.eval()
    model.train_losses = losses
    return model


def save_ego_mlp(model: EgoMLP, path: str | os.PathLike) -> None:
    """Weights, normalisation and config in one file, written atomically."""
    payload = {"format": "causalvad-ego-mlp/1", "state_dict": model.state_dict(),
               "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(model.config).items()}}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_ego_mlp(path: str | os.PathLike) -> EgoMLP:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"ego-mlp checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file
        raise ValueError(f"ego-mlp checkpoint {path} cannot be read: {e}") from None
    if not isinstance(payload, dict) or payload.get("format") != "causalvad-ego-mlp/1":
        raise ValueError(f"ego-mlp checkpoint {path}: field 'format' is not 'causalvad-ego-mlp/1'")
    cfg = payload["config"]
    model = EgoMLP(EgoMLPConfig(**{**cfg, "hidden": tuple(cfg["hidden"])}))
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return model


@torch.no_grad()
def plan_samples(planner, samples: Sequence[DrivingSample], batch_size: int = 256, transform=None) -> np.ndarray:
    """Run any planner with ``plan(inputs)`` over samples -> (F,6,2) numpy, in order.

    ``transform(inputs) -> inputs`` (e.g. ``perturb_ego_velocity``) is applied to each batch first."""
    out = []
    for start in range(0, len(samples), batch_size):
        inputs = collate([samples[i] for i in range(start, min(start + batch_size, len(samples)))]).inputs
        if transform is not None:
            inputs = transform(inputs)
        out.append(planner.plan(inputs).detach().cpu().numpy())
    return np.concatenate(out).astype(np.float64) if out else np.zeros((0, FUTURE_STEPS, 2))
