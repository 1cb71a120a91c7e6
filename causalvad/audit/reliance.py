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
also the audit's clean prediction) and replayed; the model is reached only through
``model.sites.get`` / ``set`` and hooks that count its forward passes (and read each one's plan),
and every site and hook is restored afterwards, also on error.

A site may be called several times per forward: SparseDrive's ego reads the agents through
``agents_before_planning`` in every joint motion layer and every SparseDrive-I stage. The
intervention applies at *every* call: call k of frame i is fed call k of the donor frame (the
donor's queries at the same layer / stage, the same kind of tensor), or zeros. Each call is the
ego reading the agents; replacing only one would leave the true scene readable through the others
and understate the reliance. So a recorded bank is (F, C, N, D): store frames, calls in forward
order (C = 1 for VAD), and every forward must call the site C times. Frames are keyed by store
index, not call order: a temporal model (SparseDrive; VAD with a temporal BEV) runs scenes side by
side (``engine.inference.scene_lanes``), so the frames each forward covers follow predict's schedule
at ``BATCH_SIZE``, checked against the clean pass's plans; the swap's derangement is over store
frames, so only then does it keep every donor in another scene.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from causalvad.data.store import frame_count
from causalvad.engine.inference import predict, scene_lanes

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


BATCH_SIZE = 8  # predict's batch (a temporal model: lanes), fixed so the recording and every replay run one schedule


def forward_frames(model, store, n: int, batch_size: int = BATCH_SIZE) -> list[np.ndarray]:
    """The store frames of each of ``predict``'s forward passes over the first n frames, in call order."""
    if getattr(model, "temporal", False):
        starts = np.asarray(store.scene_starts()[:n], dtype=bool).copy()
        if n:
            starts[0] = True
        return [frames for _, frames in scene_lanes(starts, batch_size)]
    return [np.arange(b, min(b + batch_size, n), dtype=np.int64) for b in range(0, n, batch_size)]


class ForwardClock:
    """Which forward pass of the model is running (-1 before the first); a forward pre-hook ticks it."""

    def __init__(self):
        self.forward = -1

    def __call__(self, module, args):
        self.forward += 1

    def now(self) -> int:
        if self.forward < 0:
            raise RuntimeError("reliance: a site was called outside a forward pass of the model")
        return self.forward


@contextlib.contextmanager
def counting_forwards(model, clock: ForwardClock, plans: list | None = None):
    """Ticks ``clock`` at every forward of ``model``; with ``plans``, appends each forward's plan (B, 6, 2)."""
    handles = [model.register_forward_pre_hook(clock)]
    if plans is not None:
        handles.append(model.register_forward_hook(lambda module, args, out: plans.append(out.plan.detach().float().cpu())))
    try:
        yield clock
    finally:
        for handle in handles:
            handle.remove()


class QueryRecorder(nn.Module):
    """Passes queries (B, N, D) to the wrapped site unchanged and keeps a CPU copy of every call, per forward."""

    def __init__(self, site: nn.Module, clock: ForwardClock):
        super().__init__()
        self.site, self.clock = site, clock
        self.forwards: list[list[torch.Tensor]] = []

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        f = self.clock.now()
        self.forwards.extend([] for _ in range(f + 1 - len(self.forwards)))
        self.forwards[f].append(queries.detach().float().cpu())
        return self.site(queries)

    def bank(self, frames: list[np.ndarray], n: int, name: str = "the site") -> torch.Tensor:
        """(n, C, N, D) every call of every frame, by store frame (``frames``: each forward's)."""
        if not any(self.forwards):
            return torch.zeros(0)
        calls = self.forwards + [[] for _ in range(len(frames) - len(self.forwards))]
        counts = sorted({len(c) for c in calls})
        if len(counts) != 1:
            raise RuntimeError(f"reliance: {name} was called {counts[0]} to {counts[-1]} times per forward pass; the replay needs a fixed number")
        first = calls[0][0]
        bank = torch.zeros(n, counts[0], *first.shape[1:])
        for f, (fr, cs) in enumerate(zip(frames, calls)):
            if any(c.shape != (len(fr), *first.shape[1:]) for c in cs):
                raise RuntimeError(f"reliance: {name} got {[tuple(c.shape) for c in cs]} in forward {f}, expected "
                                   f"{len(fr)} frames of {tuple(first.shape[1:])} at every call")
            bank[torch.as_tensor(fr)] = torch.stack(cs, 1)
        return bank


class QueryReplacement(nn.Module):
    """Feeds the wrapped site, at call k of a forward covering store frames ``frames[f]``, the
    rows ``bank[order[frames[f]], k]`` (zeros when ``bank`` is None) in place of its queries."""

    def __init__(self, site: nn.Module, bank: torch.Tensor | None, order: np.ndarray | None, frames: list[np.ndarray],
                 clock: ForwardClock):
        super().__init__()
        self.site, self.clock, self.frames = site, clock, frames
        self.bank, self.order = bank, None if order is None else np.asarray(order, dtype=np.int64)
        self.calls = [0] * len(frames)  # calls seen per forward

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        f = self.clock.now()
        if f >= len(self.frames):
            raise RuntimeError(f"reliance: the model ran {f + 1} forward passes, only {len(self.frames)} were recorded")
        k, frames = self.calls[f], self.frames[f]
        self.calls[f] += 1
        if queries.shape[0] != len(frames):
            raise RuntimeError(f"reliance: forward {f} gave the site {queries.shape[0]} frames, the recorded schedule {len(frames)}")
        if self.bank is None:
            return self.site(torch.zeros_like(queries))
        if k >= self.bank.shape[1]:
            raise RuntimeError(f"reliance: the site was called {k + 1} times in forward {f}, only {self.bank.shape[1]} were recorded")
        source = self.bank[torch.as_tensor(self.order[frames]), k]
        if source.shape != queries.shape:
            raise RuntimeError(f"reliance: recorded queries {tuple(source.shape)} do not fit the site's {tuple(queries.shape)}")
        return self.site(source.to(device=queries.device, dtype=queries.dtype))

    def check_complete(self, name: str) -> None:
        want = self.bank.shape[1] if self.bank is not None else None
        wrong = [(f, c) for f, c in enumerate(self.calls) if c == 0 or (want is not None and c != want)]
        if wrong:
            f, c = wrong[0]
            raise RuntimeError(f"reliance: site {name} was called {c} times in forward {f} of {len(self.calls)}"
                               + (f"; {want} were recorded" if want is not None else ""))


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


def record_site_inputs(model, store, limit: int = 0, progress: bool = False, also: dict | None = None) -> tuple[dict, dict]:
    """(clean predictions of ``engine.inference.predict``, {input: (F, C, N, D) queries entering
    its site: store frames, the C calls of a forward in order}) for the inputs of ``SITE_OF`` and
    of ``also`` ({input: site name}, e.g. {"objects": "objects_before_motion"})."""
    n = frame_count(store, limit)
    frames = forward_frames(model, store, n)
    clock, plans = ForwardClock(), []
    recorded = {**SITE_OF, **(also or {})}
    with counting_forwards(model, clock, plans), \
            wrapped_sites(model, {site: lambda s: QueryRecorder(s, clock) for site in recorded.values()}) as rec:
        predictions = predict(model, store, batch_size=BATCH_SIZE, limit=limit, progress=progress)
    if len(plans) != len(frames) or any(not np.array_equal(p.numpy(), predictions["plan"][fr], equal_nan=True) for p, fr in zip(plans, frames)):
        raise RuntimeError(f"reliance: predict's {len(plans)} forward passes do not cover the frames in the order "
                           f"forward_frames expects ({len(frames)} passes); the replay would mix frames up")
    return predictions, {key: rec[site].bank(frames, n, site) for key, site in recorded.items()}


def plans_with_site_inputs(model, store, target: str, bank: torch.Tensor | None, order: np.ndarray | None,
                           limit: int = 0, progress: bool = False) -> np.ndarray:
    """(F, 6, 2) plans with every call k of frame i's ``target`` ("agents" | "map") site fed
    ``bank[order[i], k]`` (``bank`` None: zeros). F = the frames ``bank`` (F, C, N, D) was recorded on."""
    if target not in SITE_OF:
        raise ValueError(f"reliance: target {target!r} is unknown; expected one of {tuple(SITE_OF)}")
    n = frame_count(store, limit)
    if bank is not None and (len(bank) != n or bank.ndim < 3 or order is None or len(order) != n):
        raise ValueError(f"reliance: {len(bank)} recorded frames (bank {tuple(bank.shape)}, expected (F, C, N, D)) and a "
                         f"permutation of {None if order is None else len(order)} for {n} frames")
    frames, clock, name = forward_frames(model, store, n), ForwardClock(), SITE_OF[target]
    with counting_forwards(model, clock), wrapped_sites(model, {name: lambda site: QueryReplacement(site, bank, order, frames, clock)}) as rep:
        plans = predict(model, store, batch_size=BATCH_SIZE, limit=limit, progress=progress)["plan"]
    rep[name].check_complete(name)
    return plans


def site_reliance(model, store, permutation: np.ndarray | None, limit: int = 0, progress: bool = False) -> dict:
    """Clean predictions and the per-frame displacement (F,) m of agents_swap, agents_zero,
    map_swap and map_zero: {'predictions': ..., 'displacement': {kind: (F,)}}. ``permutation``
    (F,) is the swap (``scene_derangement`` of the frames' scenes); None: zeroing only."""
    predictions, banks = record_site_inputs(model, store, limit=limit, progress=progress)
    out = {}
    jobs = [(target, how) for target in SITE_OF for how in ("swap", "zero") if how == "zero" or permutation is not None]
    for target, how in tqdm(jobs, desc="reliance", disable=not progress):
        bank, order = (banks[target], permutation) if how == "swap" else (None, None)
        plans = plans_with_site_inputs(model, store, target, bank, order, limit=limit)
        out[f"{target}_{how}"] = displacement(predictions["plan"], plans)
    return {"predictions": predictions, "displacement": out}
