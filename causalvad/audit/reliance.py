"""Reliance on each input, measured through the model's named planning sites.

How far does the plan move (``mean_t ‖plan'_t − plan_t‖``, m, per frame) when the planner is
given the *wrong* input?

  agents_swap / map_swap   each frame's agent queries (site ``agents_before_planning``) or map
                           queries (``map_before_planning``) replaced by those of a frame from
                           another scene: a fixed derangement of the scored frames, drawn by a
                           seeded generator, that never maps a frame into its own scene (a
                           neighbouring frame of the same drive would be nearly the same input).
  agents_zero / map_zero   the site's queries set to 0.
  ego_velocity_zero        ``ego_velocity = 0`` (``eval.robustness.perturb_ego_velocity``); this one
                           needs no site, so baselines have it too (``run.py`` computes it).

The replacement acts on the site's *input*: a SCIS module at the site (IDM) sees the swapped
queries, as it would see a real scene's. Queries are recorded in a first, clean pass (which is
also the audit's clean prediction) and replayed in order; the model is reached only through
``model.sites.get`` / ``set`` and every site is restored afterwards, also on error. Each site is
called once per forward, so the replacement walks through the frames batch by batch; a model that
calls it otherwise is caught (the frame count would not match).
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch import nn

SITE_OF = {"agents": "agents_before_planning", "map": "map_before_planning"}
RELIANCE_KINDS = ("agents_swap", "agents_zero", "map_swap", "map_zero", "ego_velocity_zero")


def displacement(plan: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(N, 6, 2), (N, 6, 2) m -> (N,) m: mean over the 6 steps of ‖other_t − plan_t‖."""
    plan, other = np.asarray(plan, np.float64), np.asarray(other, np.float64)
    if plan.shape != other.shape or plan.ndim != 3:
        raise ValueError(f"reliance: plans of shapes {plan.shape} and {other.shape}; expected two (N, 6, 2)")
    return np.linalg.norm(other - plan, axis=-1).mean(axis=1)


def scene_derangement(scenes, seed: int = 0) -> np.ndarray:
    """(F,) int: a permutation p with scenes[p[i]] != scenes[i] for every i.

    Frames are grouped by scene (groups and frames within them shuffled by ``seed``) and laid out
    in one cycle; shifting the cycle by the largest group's size m maps no frame into its own
    group whenever m <= F / 2, which is exactly when such a permutation exists."""
    scenes = np.asarray([str(s) for s in scenes])
    n = len(scenes)
    names, sizes = np.unique(scenes, return_counts=True)
    if n < 2 or sizes.max() * 2 > n:
        biggest = names[np.argmax(sizes)] if n else None
        raise ValueError(f"reliance: cannot swap every frame with a frame of another scene: scene {biggest!r} holds "
                         f"{sizes.max() if n else 0} of {n} frames (at most half may come from one scene)")
    rng = np.random.default_rng(seed)
    order = np.concatenate([rng.permutation(np.flatnonzero(scenes == name)) for name in rng.permutation(names)])
    perm = np.empty(n, dtype=np.int64)
    perm[order] = order[(np.arange(n) + sizes.max()) % n]
    return perm


class QueryRecorder(nn.Module):
    """Passes queries (B, N, D) to the wrapped site unchanged and keeps a CPU copy of them."""

    def __init__(self, site: nn.Module):
        super().__init__()
        self.site = site
        self.batches: list[torch.Tensor] = []

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        self.batches.append(queries.detach().float().cpu())
        return self.site(queries)

    def bank(self) -> torch.Tensor:
        """(F, N, D) every recorded frame, in call order."""
        return torch.cat(self.batches) if self.batches else torch.zeros(0)


class QueryReplacement(nn.Module):
    """Feeds the wrapped site ``bank[order[i]]`` (or zeros when ``bank`` is None) in place of
    frame i's queries, frames taken in call order."""

    def __init__(self, site: nn.Module, bank: torch.Tensor | None, order: np.ndarray | None, num_frames: int):
        super().__init__()
        self.site = site
        self.bank, self.order = bank, None if order is None else np.asarray(order, dtype=np.int64)
        self.num_frames = num_frames
        self.cursor = 0

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        rows = range(self.cursor, self.cursor + queries.shape[0])
        self.cursor += queries.shape[0]
        if self.cursor > self.num_frames:
            raise RuntimeError(f"reliance: the site was called for {self.cursor} frames, only {self.num_frames} were recorded")
        if self.bank is None:
            return self.site(torch.zeros_like(queries))
        source = self.bank[torch.as_tensor(self.order[rows.start:rows.stop])]
        if source.shape != queries.shape:
            raise RuntimeError(f"reliance: recorded queries {tuple(source.shape)} do not fit the site's {tuple(queries.shape)}")
        return self.site(source.to(device=queries.device, dtype=queries.dtype))


def _sites(model):
    sites = getattr(model, "sites", None)
    if sites is None:
        raise AttributeError(f"reliance: {type(model).__name__} has no 'sites'; only models with intervention sites can be audited through them")
    return sites


@contextlib.contextmanager
def wrapped_sites(model, wrappers: dict):
    """``with wrapped_sites(model, {site_name: lambda original: module}):`` then every site restored."""
    sites = _sites(model)
    originals = {name: sites.get(name) for name in wrappers}
    installed = {}
    try:
        for name, make in wrappers.items():
            installed[name] = make(originals[name])
            sites.set(name, installed[name])
        yield installed
    finally:
        for name, module in originals.items():
            sites.set(name, module)


def record_site_inputs(model, store, limit: int = 0, progress: bool = False) -> tuple[dict, dict]:
    """(clean predictions of ``engine.inference.predict``, {input: (F, N, D) queries entering its site})."""
    from causalvad.engine.inference import predict

    with wrapped_sites(model, {site: QueryRecorder for site in SITE_OF.values()}) as rec:
        predictions = predict(model, store, limit=limit, progress=progress)
    return predictions, {key: rec[site].bank() for key, site in SITE_OF.items()}


def plans_with_site_inputs(model, store, target: str, bank: torch.Tensor | None, order: np.ndarray | None,
                           limit: int = 0, progress: bool = False) -> np.ndarray:
    """(F, 6, 2) plans with frame i's ``target`` ("agents" | "map") queries replaced by
    ``bank[order[i]]`` (``bank`` None: by zeros). F = the frames ``bank`` was recorded on."""
    from causalvad.engine.inference import predict

    if target not in SITE_OF:
        raise ValueError(f"reliance: target {target!r} is unknown; expected one of {tuple(SITE_OF)}")
    n = min(len(store), limit) if limit > 0 else len(store)
    if bank is not None and (len(bank) != n or order is None or len(order) != n):
        raise ValueError(f"reliance: {len(bank)} recorded frames and a permutation of {None if order is None else len(order)} for {n} frames")
    with wrapped_sites(model, {SITE_OF[target]: lambda site: QueryReplacement(site, bank, order, n)}) as rep:
        plans = predict(model, store, limit=limit, progress=progress)["plan"]
    if rep[SITE_OF[target]].cursor != n:
        raise RuntimeError(f"reliance: site {SITE_OF[target]} saw {rep[SITE_OF[target]].cursor} frames for {n} predicted")
    return plans


def site_reliance(model, store, permutation: np.ndarray | None, limit: int = 0, progress: bool = False) -> dict:
    """Clean predictions and the per-frame displacement (F,) m of agents_swap, agents_zero,
    map_swap and map_zero: {'predictions': ..., 'displacement': {kind: (F,)}}. ``permutation``
    (F,) is the swap (``scene_derangement`` of the frames' scenes); None: zeroing only."""
    from tqdm import tqdm

    predictions, banks = record_site_inputs(model, store, limit=limit, progress=progress)
    out = {}
    jobs = [(target, how) for target in SITE_OF for how in ("swap", "zero") if how == "zero" or permutation is not None]
    for target, how in tqdm(jobs, desc="reliance", disable=not progress):
        bank, order = (banks[target], permutation) if how == "swap" else (None, None)
        plans = plans_with_site_inputs(model, store, target, bank, order, limit=limit)
        out[f"{target}_{how}"] = displacement(predictions["plan"], plans)
    return {"predictions": predictions, "displacement": out}
