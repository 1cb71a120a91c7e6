"""Point values and bootstrap intervals of audit metrics, one planner or several seeds.

Every audit number is a combination of *ratios of frame sums*:

    value_s = offset + Σ_k coef_k · (Σ_f w_k[s, f] · x_k[s, f]) / (Σ_f w_k[s, f])

for seed s of a planner, over F frames (or pairs) f; a plain mean has w = 1, a conditional rate
(brake recall: x = plan brakes, w = expert brakes) has a 0/1 weight, the balanced event score is
0.5 + 0.5 · recall − 0.5 · false-brake rate. The planner's value is the mean over its seeds.

Bootstrap (percentile method, ``n_boot`` replicates, default 2000, seeded ``numpy`` generator):
each replicate draws F frames with replacement (as a count per frame, so a replicate is a matrix
product, never a Python loop over frames) and, for a planner with S seeds, S seeds with
replacement; the replicate's value is the mean over the drawn seeds of each seed's value on the
drawn frames. For the *paired difference* of two planners the frame draw is shared (both were
scored on the same frames, so frame difficulty cancels) and each planner draws its own seeds:
the hierarchical bootstrap. A replicate whose denominator is 0 (no expert-braking frame drawn)
has no value and is left out; the count used is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_REPLICATES = 2000
DEFAULT_CONFIDENCE = 0.95
_CHUNK_CELLS = 1 << 22  # replicates x frames per count matrix (32 MiB of float64)


@dataclass(frozen=True)
class Estimand:
    """``parts``: ((x, w), ...) each (S, F) float (x may be NaN where w is 0); ``coefs`` per part."""

    parts: tuple
    coefs: tuple
    offset: float = 0.0

    def __post_init__(self):
        shapes = {np.shape(a) for part in self.parts for a in part}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise ValueError(f"estimand: every x and w must be one (S, F) shape, got {sorted(shapes)}")
        if len(self.coefs) != len(self.parts):
            raise ValueError(f"estimand: {len(self.parts)} parts but {len(self.coefs)} coefficients")

    @property
    def num_seeds(self) -> int:
        return int(np.shape(self.parts[0][0])[0])

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.parts[0][0])[1])

    def seed_values(self, counts: np.ndarray | None = None) -> np.ndarray:
        """(R, S) the value of every seed on R frame draws ``counts`` (R, F); None = the frames as they are."""
        counts = np.ones((1, self.num_frames)) if counts is None else counts
        total = np.full((len(counts), self.num_seeds), float(self.offset))
        for (x, w), coef in zip(self.parts, self.coefs):
            w = np.asarray(w, dtype=np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                wx = np.where(w > 0, w * np.asarray(x, dtype=np.float64), 0.0)  # x is NaN only where w is 0
                total = total + coef * (counts @ wx.T) / (counts @ w.T)
        return total


def ratio(x, w=None) -> Estimand:
    """The weighted mean Σ w x / Σ w of one planner's per-frame values; x, w (F,) or (S, F)."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    w = np.ones_like(x) if w is None else np.atleast_2d(np.asarray(w, dtype=np.float64))
    return Estimand(((x, np.broadcast_to(w, x.shape)),), (1.0,))


def point(est: Estimand) -> dict:
    """{'value': mean over seeds, 'std': std over seeds (ddof 1; None for one seed), 'seeds': S}."""
    per_seed = est.seed_values()[0]
    std = float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None
    return {"value": float(np.mean(per_seed)), "std": std, "seeds": len(per_seed)}


def _frame_counts(rng: np.random.Generator, rows: int, frames: int) -> np.ndarray:
    """(rows, frames) how often each frame is drawn in each of ``rows`` draws of ``frames`` frames."""
    draws = rng.integers(0, frames, size=(rows, frames))
    flat = (np.arange(rows)[:, None] * frames + draws).ravel()
    return np.bincount(flat, minlength=rows * frames).reshape(rows, frames).astype(np.float64)


def _seed_mean(values: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(R, S) -> (R,): each row's mean over S seeds drawn with replacement."""
    rows, seeds = values.shape
    pick = rng.integers(0, seeds, size=(rows, seeds))
    return values[np.arange(rows)[:, None], pick].mean(axis=1)


def replicates(estimands: list[Estimand], n_boot: int = DEFAULT_REPLICATES, seed: int = 0) -> np.ndarray:
    """(len(estimands), n_boot) replicate values; the frame draw is shared by all estimands,
    the seed draw is each estimand's own. NaN where a replicate has no value."""
    frames = {e.num_frames for e in estimands}
    if len(frames) != 1:
        raise ValueError(f"bootstrap: estimands over different frame counts {sorted(frames)}; align them first")
    n_frames = frames.pop()
    out = np.full((len(estimands), n_boot), np.nan)
    if n_frames == 0 or n_boot <= 0:
        return out
    rng = np.random.default_rng(seed)
    chunk = max(1, _CHUNK_CELLS // n_frames)
    for start in range(0, n_boot, chunk):
        rows = min(chunk, n_boot - start)
        counts = _frame_counts(rng, rows, n_frames)
        for i, est in enumerate(estimands):
            out[i, start:start + rows] = _seed_mean(est.seed_values(counts), rng)
    return out


def percentile_interval(values: np.ndarray, confidence: float) -> dict:
    """{'ci': [lo, hi], 'replicates'}: the percentile interval of the finite replicate values."""
    ok = values[np.isfinite(values)]
    if not len(ok):
        return {"ci": [None, None], "replicates": 0}
    tail = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(ok, [tail, 100.0 - tail])
    return {"ci": [float(lo), float(hi)], "replicates": int(len(ok))}


def interval(est: Estimand, n_boot: int = DEFAULT_REPLICATES, seed: int = 0, confidence: float = DEFAULT_CONFIDENCE) -> dict:
    """``point(est)`` plus its bootstrap interval: {'value', 'std', 'seeds', 'ci': [lo, hi], 'replicates'}."""
    return {**point(est), **percentile_interval(replicates([est], n_boot, seed)[0], confidence)}


def difference_interval(est: Estimand, reference: Estimand, n_boot: int = DEFAULT_REPLICATES, seed: int = 0,
                        confidence: float = DEFAULT_CONFIDENCE) -> dict:
    """(est − reference): {'value', 'ci': [lo, hi], 'replicates'} by the hierarchical paired bootstrap."""
    reps = replicates([est, reference], n_boot, seed)
    value = point(est)["value"] - point(reference)["value"]
    return {"value": float(value), **percentile_interval(reps[0] - reps[1], confidence)}
