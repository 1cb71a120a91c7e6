"""The causal-robustness transforms: ego-velocity perturbation and context noise.

Ego-velocity perturbation (the paper's "reliance on ego status" table: x0.0, x0.5, x1.5 and a
fixed 100 m/s). It changes every velocity signal a planner may read from ``Inputs``:

* ``ego_status[:, 0:2]`` (vx, vy, m/s, ego frame): the planner's input when the model is built
  with ``ego_status="can_bus_planner"``, and the EgoMLP baseline's;
* ``can_bus[:, 13:16]`` (velocity, m/s): read by the CAN-bus MLP that VAD-tiny adds to every BEV
  query;
* ``can_bus[:, 0:3]`` (ego translation since the previous key frame, m): it is the speed times
  0.5 s, so the CAN-bus MLP can read the speed from it too. Scaled by default
  (``scale_translation_delta=True``) so that x0.0 really removes the speed from the CAN bus.
  Beware: the camera BEV encoder also aligns the previous BEV by this delta, so with a camera
  model and temporal BEV the perturbation also shifts that alignment (as a wrong odometry
  would). Set False to leave it.
* ``ego_history`` (past positions, m): our VAD never reads it (VAD-tiny neither); the EgoMLP
  baseline does. Left alone by default (``scale_history=False``); True scales the past positions
  about the origin by the same factor (for a fixed speed: by fixed / current speed).

Acceleration, yaw rate, rotation and yaw entries are never touched. A fixed speed keeps each
vector's direction and sets its magnitude (translation delta: fixed x 0.5 s); a vector that is
(nearly) zero points straight ahead instead: +y for ``ego_status`` (x right, y forward) and
``can_bus[13 + can_bus_forward_axis]`` for the CAN bus (default axis 0: nuScenes' x-forward
convention, as the store's samples use); a zero translation delta (a scene start) stays zero.

Context noise (the paper's "context-noise counterfactual test"): uniform noise added to the
agent queries (ego-agent) or the map queries (ego-map) as they enter planning:
``noise = magnitude * U(-1, 1) * scale`` with ``scale`` computed per sample from the tensor
itself; the paper gives no scale, we choose (``scale="std"``, a config value):

  "std"      standard deviation of the sample's (N, D) entries (population, ddof 0)
  "rms"      root mean square of the entries
  "absmean"  mean absolute value of the entries
  "none"     1 (absolute noise)

so that magnitude 0.5 / 0.7 / 0.9 means "half / 0.7 / 0.9 of the tensor's own spread".
``where="input"`` (default) adds the noise to the queries the site receives, before any SCIS
module there (IDM then sees the noisy queries, as the planner would); ``"output"`` adds it to
what the site returns. For VAD (identity sites) both are the same. The noise is drawn from a
``torch.Generator`` seeded by ``seed``: the same seed and the same sequence of calls give the
same noise. The model is reached only through ``model.sites`` (``Sites.get`` / ``Sites.set``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.geometry import STEP_S

NOISE_TARGETS = {"agent": "agents_before_planning", "map": "map_before_planning"}
NOISE_SCALES = ("std", "rms", "absmean", "none")
_EPS_SPEED = 1e-3  # m/s: below this a velocity has no direction


@dataclass
class EgoVelocityPerturbation:
    factor: float | None = None          # multiply every velocity signal
    fixed_mps: float | None = None       # or set its magnitude (m/s)
    scale_translation_delta: bool = True
    scale_history: bool = False
    can_bus_forward_axis: int = 0        # which of can_bus[13:16] points forward for a standing ego

    def __post_init__(self):
        if (self.factor is None) == (self.fixed_mps is None):
            raise ValueError("ego-velocity perturbation: give exactly one of factor or fixed_mps")

    def name(self) -> str:
        return f"x{self.factor:g}" if self.factor is not None else f"{self.fixed_mps:g}mps"


def _set_magnitude(v: torch.Tensor, magnitude: float, forward: torch.Tensor | None) -> torch.Tensor:
    """v (B,K) -> vectors of the given magnitude along v; along ``forward`` (K,) where v ~ 0 (or kept 0 if None)."""
    norm = v.norm(dim=-1, keepdim=True)
    moving = norm > _EPS_SPEED
    direction = torch.where(moving, v / norm.clamp_min(_EPS_SPEED), torch.zeros_like(v) if forward is None else forward.expand_as(v))
    return direction * magnitude


def perturb_ego_velocity(inputs: Inputs, factor: float | None = None, fixed_mps: float | None = None,
                         config: EgoVelocityPerturbation | None = None) -> Inputs:
    """A copy of ``inputs`` with its ego-velocity signals scaled by ``factor`` or set to ``fixed_mps``."""
    cfg = config if config is not None else EgoVelocityPerturbation(factor=factor, fixed_mps=fixed_mps)
    status = inputs.ego_status.clone()
    can_bus = inputs.can_bus.clone()
    history = inputs.ego_history.clone()
    v = status[:, 0:2]
    speed = v.norm(dim=-1)
    if cfg.factor is not None:
        status[:, 0:2] = v * cfg.factor
        can_bus[:, 13:16] = can_bus[:, 13:16] * cfg.factor
        if cfg.scale_translation_delta:
            can_bus[:, 0:3] = can_bus[:, 0:3] * cfg.factor
        if cfg.scale_history:
            history = history * cfg.factor
    else:
        fixed = float(cfg.fixed_mps)
        status[:, 0:2] = _set_magnitude(v, fixed, v.new_tensor([0.0, 1.0]))
        forward = can_bus.new_zeros(3)
        forward[cfg.can_bus_forward_axis] = 1.0
        can_bus[:, 13:16] = _set_magnitude(can_bus[:, 13:16], fixed, forward)
        if cfg.scale_translation_delta:
            can_bus[:, 0:3] = _set_magnitude(can_bus[:, 0:3], fixed * STEP_S, None)
        if cfg.scale_history:
            ratio = fixed / speed.clamp_min(_EPS_SPEED)
            steps = torch.arange(history.shape[1], 0, -1, dtype=history.dtype, device=history.device) * STEP_S
            standing = torch.stack([torch.zeros_like(steps), -fixed * steps], dim=-1)  # straight behind
            history = torch.where((speed > _EPS_SPEED)[:, None, None], history * ratio[:, None, None], standing.expand_as(history))
    return inputs.replace(ego_status=status, can_bus=can_bus, ego_history=history)


def _noise_scale(x: torch.Tensor, scale: str) -> torch.Tensor:
    flat = x.reshape(x.shape[0], -1)
    if scale == "std":
        s = flat.std(dim=1, unbiased=False)
    elif scale == "rms":
        s = flat.pow(2).mean(dim=1).sqrt()
    elif scale == "absmean":
        s = flat.abs().mean(dim=1)
    elif scale == "none":
        s = torch.ones(flat.shape[0], dtype=x.dtype, device=x.device)
    else:
        raise ValueError(f"context noise: scale {scale!r} is unknown; expected one of {NOISE_SCALES}")
    return s.reshape(-1, *([1] * (x.dim() - 1)))


class ContextNoise(nn.Module):
    """Wraps a query site: ``site(queries (B,N,D)) -> (B,N,D)`` with uniform noise added.

    noise = magnitude * U(-1, 1) * scale(queries), scale per sample (see the module doc)."""

    def __init__(self, site_module: nn.Module, magnitude: float, seed: int = 0, scale: str = "std", where: str = "input"):
        super().__init__()
        if scale not in NOISE_SCALES:
            raise ValueError(f"context noise: scale {scale!r} is unknown; expected one of {NOISE_SCALES}")
        if where not in ("input", "output"):
            raise ValueError(f"context noise: where {where!r} is unknown; expected 'input' or 'output'")
        self.site = site_module
        self.magnitude = float(magnitude)
        self.scale = scale
        self.where = where
        self.generator = torch.Generator(device="cpu")
        self.generator.manual_seed(int(seed))

    def noise_like(self, x: torch.Tensor) -> torch.Tensor:
        u = torch.rand(x.shape, generator=self.generator, dtype=torch.float32).to(device=x.device, dtype=x.dtype)
        return self.magnitude * (2 * u - 1) * _noise_scale(x.detach(), self.scale)

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        if self.where == "input":
            return self.site(queries + self.noise_like(queries))
        out = self.site(queries)
        return out + self.noise_like(out)


@contextlib.contextmanager
def context_noise(model: nn.Module, target: str = "agent", magnitude: float = 0.7, seed: int = 0,
                  scale: str = "std", where: str = "input"):
    """``with context_noise(model, "agent"|"map", 0.7, seed=0):`` wraps the planning site, then restores it."""
    if target not in NOISE_TARGETS:
        raise ValueError(f"context noise: target {target!r} is unknown; expected one of {tuple(NOISE_TARGETS)}")
    sites = getattr(model, "sites", None)
    if sites is None:
        raise AttributeError(f"context noise: {type(model).__name__} has no 'sites'; only models with intervention sites can be perturbed")
    name = NOISE_TARGETS[target]
    original = sites.get(name)
    wrapper = ContextNoise(original, magnitude, seed=seed, scale=scale, where=where)
    sites.set(name, wrapper)
    try:
        yield wrapper
    finally:
        sites.set(name, original)
