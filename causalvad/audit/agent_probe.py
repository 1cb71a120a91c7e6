"""What do the agent queries handed to the planner hold? A linear probe (issue 10, item 9).

The ego query can use only what reaches the ``agents_before_planning`` site. If a ridge
regression reads an agent's speed and braking off its query there, the planner is handed the
cause and does not use it; if not, the agent path loses it before planning. The probe is linear
because the ego-agent attention takes each agent's content through a linear value projection
(only its weight is a nonlinear function of the key).

Rows: each predicted object query matched to a ground-truth agent (``agent_use.match_indices``).
Targets, from that agent's ground truth (ego frame at t = 0):

  x, y          box centre (m); the planner also reads it through the key position, so it is
                the probe's sanity row rather than news
  speed         ‖v‖ now (m/s)
  speed_change  speed over the last future step (2.5 -> 3.0 s) minus ``speed`` (m/s); < 0 brakes
  travel_3s     ‖position at 3.0 s - position now‖ (m)

A row whose agent lacks the 2.5 s or 3.0 s future position has NaN in the last two targets and
is left out of them. Three feature sets, each standardised on the fitting rows:

  objects   the object query entering motion (``objects_before_motion``): what detection hands on
  agents    the agent query entering planning (``agents_before_planning``, motion's output)
  decoded   the model's own estimates of the five targets (``decoded_features``): what its
            detection and motion heads state explicitly

A site called more than once per forward (SparseDrive: once per stage) gives its last call.

Ridge per target, its alpha picked by scene-grouped K-fold cross-validation on the fitting
frames only (train; the middle alpha where there are fewer scenes than folds); R^2 on each scored
split, so nothing is selected on what is scored. R^2 = 1 - SSE / SST is a ratio of sums, so its 95 %
interval is the audit's bootstrap (``eval/bootstrap.py``) with scenes drawn, not rows: the agents of
one drive are not independent.
"""

from __future__ import annotations

import numpy as np

from causalvad.audit.agent_use import MAX_DIST_M, match_indices
from causalvad.audit.reliance import record_site_inputs
from causalvad.eval.bootstrap import Estimand, interval
from causalvad.geometry import STEP_S

PROBE_TARGETS = ("x", "y", "speed", "speed_change", "travel_3s")
FEATURE_KINDS = ("objects", "agents", "decoded")
ALPHAS = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)


def agent_targets(boxes: np.ndarray, velocities: np.ndarray, future: np.ndarray, future_mask: np.ndarray) -> np.ndarray:
    """One frame's ground truth -> (N, 5) targets in ``PROBE_TARGETS`` order.

    boxes (N, 7) m; velocities (N, 2) m/s; future (N, 6, 2) m at 0.5 ... 3.0 s; future_mask (N, 6)."""
    boxes, velocities = np.asarray(boxes, np.float64).reshape(-1, 7), np.asarray(velocities, np.float64).reshape(-1, 2)
    future, mask = np.asarray(future, np.float64).reshape(-1, 6, 2), np.asarray(future_mask, bool).reshape(-1, 6)
    speed = np.linalg.norm(velocities, axis=1)
    ok = mask[:, 4] & mask[:, 5]
    end_speed = np.linalg.norm(future[:, 5] - future[:, 4], axis=1) / STEP_S
    travel = np.linalg.norm(future[:, 5] - boxes[:, :2], axis=1)
    return np.stack([boxes[:, 0], boxes[:, 1], speed,
                     np.where(ok, end_speed - speed, np.nan), np.where(ok, travel, np.nan)], axis=1)


def decoded_features(det_boxes: np.ndarray, det_velocities: np.ndarray, motion_trajs: np.ndarray,
                     motion_scores: np.ndarray) -> np.ndarray:
    """One frame's decoded outputs -> (Q, 5): the model's own estimate of each target of
    ``PROBE_TARGETS`` (centre; speed of the decoded velocity; the most likely motion mode's speed
    over its last step minus that speed; its 3 s end point's distance from the centre), so that a
    linear probe of them needs no norm it cannot form. det_boxes (Q, 7) m; det_velocities (Q, 2)
    m/s; motion_trajs (Q, K, 6, 2) ego-frame positions (m); motion_scores (Q, K)."""
    best = np.argmax(motion_scores, axis=1)
    mode = motion_trajs[np.arange(len(best)), best].astype(np.float64)  # (Q, 6, 2)
    centre = det_boxes[:, :2].astype(np.float64)
    speed = np.linalg.norm(det_velocities.astype(np.float64), axis=1)
    end_speed = np.linalg.norm(mode[:, -1] - mode[:, -2], axis=1) / STEP_S
    return np.stack([centre[:, 0], centre[:, 1], speed, end_speed - speed, np.linalg.norm(mode[:, -1] - centre, axis=1)], axis=1)


def _ridge_weights(x: np.ndarray, y: np.ndarray, alpha: float) -> np.ndarray:
    """x (n, d) standardised with a bias column last, y (n,) -> (d,); the bias is not penalised."""
    penalty = np.full(x.shape[1], alpha)
    penalty[-1] = 0.0
    return np.linalg.solve(x.T @ x + np.diag(penalty), x.T @ y)


def r2_interval(y: np.ndarray, fitted: np.ndarray, reference_mean: float, scenes: np.ndarray,
                replicates: int = 1000, seed: int = 0) -> list:
    """[lo, hi] of ``r2`` with the rows' scenes resampled: 1 - (Σ_s SSE_s) / (Σ_s SST_s) as the
    audit's ratio estimand over scenes. [NaN, NaN] with fewer than 2 scenes."""
    names, inverse = np.unique(np.asarray(scenes), return_inverse=True)
    if len(names) < 2:
        return [float("nan"), float("nan")]
    sse = np.bincount(inverse, weights=(np.asarray(y, np.float64) - fitted) ** 2, minlength=len(names))
    sst = np.bincount(inverse, weights=(np.asarray(y, np.float64) - reference_mean) ** 2, minlength=len(names))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(sst > 0, sse / sst, np.nan)
    est = interval(Estimand(((share[None], sst[None]),), (-1.0,), offset=1.0), n_boot=replicates, seed=seed)
    return [np.nan if c is None else c for c in est["ci"]]


def r2(y: np.ndarray, fitted: np.ndarray, reference_mean: float) -> float:
    """1 - SSE / SST, SST about ``reference_mean`` (the fitting rows' mean): the probe against
    predicting the training mean. NaN with fewer than 2 rows or no spread."""
    y, fitted = np.asarray(y, np.float64), np.asarray(fitted, np.float64)
    sst = float(((y - reference_mean) ** 2).sum())
    if len(y) < 2 or sst == 0.0:
        return float("nan")
    return 1.0 - float(((y - fitted) ** 2).sum()) / sst


class Probe:
    """Ridge probes of every target from one feature set. ``fit(x (n, d), y (n, 5), groups (n,))``
    then ``score(x, y, scenes (n,)) -> {target: {'r2', 'ci', 'rows'}}``."""

    def __init__(self, alphas=ALPHAS, folds: int = 5):
        if not alphas or folds < 2:
            raise ValueError(f"probe: alphas {alphas} and folds {folds}; expected at least one alpha and 2 folds")
        self.alphas, self.folds = tuple(float(a) for a in alphas), int(folds)

    def _design(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, np.float64) - self.mean) / self.std
        return np.concatenate([z, np.ones((len(z), 1))], axis=1)

    def _pick_alpha(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> float:
        names = np.unique(groups)
        if len(names) < self.folds:
            return self.alphas[len(self.alphas) // 2]
        fold_of = {g: i % self.folds for i, g in enumerate(np.random.default_rng(0).permutation(names))}
        fold = np.array([fold_of[g] for g in groups])
        errors = []
        for alpha in self.alphas:
            sse = 0.0
            for k in range(self.folds):
                w = _ridge_weights(x[fold != k], y[fold != k], alpha)
                sse += float(((x[fold == k] @ w - y[fold == k]) ** 2).sum())
            errors.append(sse)
        return self.alphas[int(np.argmin(errors))]

    def fit(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> "Probe":
        x, y, groups = np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(groups)
        if x.ndim != 2 or y.shape != (len(x), len(PROBE_TARGETS)) or len(groups) != len(x):
            raise ValueError(f"probe: features {x.shape}, targets {y.shape}, groups {groups.shape}; expected (n, d), "
                             f"(n, {len(PROBE_TARGETS)}) and (n,)")
        self.mean, self.std = x.mean(0), np.where(x.std(0) > 0, x.std(0), 1.0)
        design = self._design(x)
        self.weights, self.alpha, self.target_mean, self.fit_rows = {}, {}, {}, {}
        for j, name in enumerate(PROBE_TARGETS):
            keep = np.isfinite(y[:, j])
            if keep.sum() < 2:
                continue
            self.alpha[name] = self._pick_alpha(design[keep], y[keep, j], groups[keep])
            self.weights[name] = _ridge_weights(design[keep], y[keep, j], self.alpha[name])
            self.target_mean[name], self.fit_rows[name] = float(y[keep, j].mean()), int(keep.sum())
        return self

    def score(self, x: np.ndarray, y: np.ndarray, scenes: np.ndarray, replicates: int = 1000, seed: int = 0) -> dict:
        design, y, scenes = self._design(x), np.asarray(y, np.float64), np.asarray(scenes)
        out = {}
        for j, name in enumerate(PROBE_TARGETS):
            keep = np.isfinite(y[:, j])
            if name not in self.weights:
                out[name] = {"r2": float("nan"), "ci": [float("nan")] * 2, "rows": int(keep.sum())}
                continue
            fitted, mean = design[keep] @ self.weights[name], self.target_mean[name]
            out[name] = {"r2": r2(y[keep, j], fitted, mean),
                         "ci": r2_interval(y[keep, j], fitted, mean, scenes[keep], replicates, seed), "rows": int(keep.sum())}
        return out


def probe_rows(model, store, limit: int = 0, max_dist_m: float = MAX_DIST_M, progress: bool = False) -> dict:
    """The matched (query, agent) rows of the first ``limit`` frames of ``store`` (0 = all):
    objects (n, D), agents (n, D), decoded (n, 5), targets (n, 5), scene (n,), and frames."""
    predictions, banks = record_site_inputs(model, store, limit=limit, progress=progress, also={"objects": "objects_before_motion"})
    sites = {kind: banks[kind][:, -1].numpy() for kind in ("objects", "agents")}  # (F, Q, D) each
    rows = {"objects": [], "agents": [], "decoded": [], "targets": [], "scene": []}
    for i, token in enumerate(predictions["token"]):
        sample = store[i]
        if sample.token != str(token):
            raise RuntimeError("agent probe: predictions are not in store order")
        gt_of = match_indices(predictions["det_boxes"][i, :, :2], predictions["det_scores"][i], sample.boxes[:, :2], max_dist_m)
        hit = np.flatnonzero(gt_of >= 0)
        targets = agent_targets(sample.boxes, sample.velocities, sample.agent_future, sample.agent_future_mask)
        decoded = decoded_features(predictions["det_boxes"][i], predictions["det_velocities"][i],
                                   predictions["motion_trajs"][i], predictions["motion_scores"][i])
        for kind, queries in sites.items():
            rows[kind].append(queries[i, hit])
        rows["decoded"].append(decoded[hit])
        rows["targets"].append(targets[gt_of[hit]])
        rows["scene"].append(np.full(len(hit), sample.scene, dtype=object))
    return {**{kind: np.concatenate(rows[kind]).reshape(-1, q.shape[-1]).astype(np.float64) for kind, q in sites.items()},
            "decoded": np.concatenate(rows["decoded"]).reshape(-1, len(PROBE_TARGETS)),
            "targets": np.concatenate(rows["targets"]).reshape(-1, len(PROBE_TARGETS)),
            "scene": np.concatenate(rows["scene"]).astype(np.str_), "frames": len(predictions["token"])}


def agent_probe(model, fit_store, scored_stores: dict, fit_limit: int = 2000, limit: int = 0,
                max_dist_m: float = MAX_DIST_M, progress: bool = False) -> dict:
    """Fit the probes on ``fit_store``'s first ``fit_limit`` frames; score them on each of
    ``scored_stores`` ({split: store}, first ``limit`` frames). -> {'fit': {split, frames, rows,
    alpha}, 'splits': {split: {frames, kind: {target: {r2, ci, rows}}}}} for each kind of ``FEATURE_KINDS``."""
    fit = probe_rows(model, fit_store, limit=fit_limit, max_dist_m=max_dist_m, progress=progress)
    if len(fit["scene"]) < 2:
        raise ValueError(f"agent probe: {fit_store.split} gives {len(fit['scene'])} matched agents in its first "
                         f"{fit['frames']} frames; the probe needs at least 2")
    probes = {kind: Probe().fit(fit[kind], fit["targets"], fit["scene"]) for kind in FEATURE_KINDS}
    out = {"fit": {"split": fit_store.split, "frames": fit["frames"], "rows": int(len(fit["scene"])),
                   "alpha": {kind: p.alpha for kind, p in probes.items()}}, "splits": {}}
    for split, store in scored_stores.items():
        rows = probe_rows(model, store, limit=limit, max_dist_m=max_dist_m, progress=progress)
        out["splits"][split] = {"frames": rows["frames"],
                                **{kind: p.score(rows[kind], rows["targets"], rows["scene"]) for kind, p in probes.items()}}
    return out
