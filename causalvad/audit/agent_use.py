"""Does the planner use the agents in front of it? The agent-use diagnosis (issue 10, item 9).

Per scored frame, from one clean pass and one ablated pass through the planning sites:

  matched agents       the predicted object queries matched one-to-one to a ground-truth box:
                       predictions taken by descending score, each takes the nearest unmatched
                       ground-truth centre within ``max_dist_m`` (2 m, nuScenes' loosest
                       detection threshold; class-agnostic, since the planner should avoid a
                       mislabelled car too). These are the "true agents" the ego query should
                       read.
  share_matched        Σ ego-agent attention (head-averaged, as the predictions file stores it)
                       over the matched queries, in [0, 1]
  uniform_share        matched / Q: the share uniform attention would give (the bar to beat)
  entropy, max_weight  of the ego-agent attention (nats; the maximum is ln Q)
  lead_weight          Q × the weight on the query matched to the lead, the nearest ground-truth
                       agent ahead in the ego's lane (``lead_index``): 1 is uniform attention.
                       The lead is the agent a braking decision most often hangs on. NaN where
                       no lead is there or no query is matched to it.
  removed_m            mean over the 6 steps of ‖plan' − plan‖ (m) when the matched agents'
                       queries are zeroed at the ``agents_before_planning`` site, at every
                       call of it (the other queries, and everything upstream, unchanged).
                       Frames without a matched agent move 0 by construction and are left out
                       of its mean.

``agent_use(model, store)`` returns the per-frame arrays; ``summarize_agent_use`` the means with a
95 % interval from the audit's bootstrap (``eval/bootstrap.py``) over scenes. The model is reached only
through its sites (``reliance.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from causalvad.audit.reliance import displacement, plans_with_site_inputs, record_site_inputs
from causalvad.eval.bootstrap import interval, ratio
from causalvad.world.roads import LANE_WIDTH

MAX_DIST_M = 2.0
LANE_HALF_WIDTH_M = LANE_WIDTH / 2
LEAD_RANGE_M = 30.0


def match_indices(pred_xy: np.ndarray, pred_scores: np.ndarray, gt_xy: np.ndarray, max_dist_m: float = MAX_DIST_M) -> np.ndarray:
    """pred_xy (Q, 2) m, pred_scores (Q,), gt_xy (N, 2) m -> (Q,) int64: the GT box each
    prediction is matched to, -1 for none.

    Greedy by descending score (ties: lower index first); each prediction takes the nearest
    still-unmatched GT centre within ``max_dist_m``."""
    pred_xy, gt_xy = np.asarray(pred_xy, np.float64).reshape(-1, 2), np.asarray(gt_xy, np.float64).reshape(-1, 2)
    gt_of = np.full(len(pred_xy), -1, dtype=np.int64)
    free = np.ones(len(gt_xy), dtype=bool)
    if len(gt_xy) == 0:
        return gt_of
    dist = np.linalg.norm(pred_xy[:, None] - gt_xy[None], axis=-1)  # (Q, N)
    for q in np.argsort(-np.asarray(pred_scores, np.float64), kind="stable"):
        d = np.where(free, dist[q], np.inf)
        g = int(np.argmin(d))
        if d[g] <= max_dist_m:
            gt_of[q], free[g] = g, False
    return gt_of


def lead_index(gt_xy: np.ndarray, half_width_m: float = LANE_HALF_WIDTH_M, range_m: float = LEAD_RANGE_M) -> int:
    """gt_xy (N, 2) m, ego frame -> the nearest agent with |x| < ``half_width_m`` and
    0 < y < ``range_m`` (a straight corridor: on a curve it misses a lead the lane bends to), or -1."""
    xy = np.asarray(gt_xy, np.float64).reshape(-1, 2)
    ahead = np.flatnonzero((np.abs(xy[:, 0]) < half_width_m) & (xy[:, 1] > 0) & (xy[:, 1] < range_m))
    return int(ahead[np.argmin(xy[ahead, 1])]) if len(ahead) else -1


def attention_stats(attention: np.ndarray, matched: np.ndarray) -> dict:
    """attention (F, Q) rows summing to 1, matched (F, Q) bool -> per-frame arrays (F,):
    share_matched, uniform_share, entropy (nats), max_weight."""
    a = np.asarray(attention, np.float64)
    m = np.asarray(matched, bool)
    if a.shape != m.shape or a.ndim != 2:
        raise ValueError(f"agent use: attention {a.shape} and matched {m.shape}; expected two (F, Q)")
    return {
        "share_matched": (a * m).sum(1),
        "uniform_share": m.mean(1),
        "entropy": -(a * np.log(np.clip(a, 1e-12, None))).sum(1),
        "max_weight": a.max(1),
    }


def agent_use(model, store, limit: int = 0, max_dist_m: float = MAX_DIST_M, progress: bool = False) -> dict:
    """Per-frame arrays over the first ``limit`` frames of ``store`` (0 = all): token, matched
    (F,) count, share_matched, uniform_share, entropy, max_weight, removed_m (NaN where no agent
    is matched), lead_weight (NaN where no lead is matched), scene."""
    predictions, banks = record_site_inputs(model, store, limit=limit, progress=progress)
    n = len(predictions["token"])
    samples = [store[i] for i in range(n)]
    if [s.token for s in samples] != [str(t) for t in predictions["token"]]:
        raise RuntimeError("agent use: predictions are not in store order")
    gt_of = np.stack([match_indices(predictions["det_boxes"][i, :, :2], predictions["det_scores"][i], s.boxes[:, :2], max_dist_m)
                      for i, s in enumerate(samples)])
    matched = gt_of >= 0
    attention = predictions["ego_agent_attention"]
    lead_weight = np.full(n, np.nan)
    for i, s in enumerate(samples):
        lead = lead_index(s.boxes[:, :2])
        q = np.flatnonzero((gt_of[i] == lead) & (lead >= 0))
        if len(q):
            lead_weight[i] = attention[i, q[0]] * attention.shape[1]
    agents = banks["agents"]  # (F, C, Q, D): every call of the site (SparseDrive: each layer / stage) loses the matched agents
    removed_bank = agents.masked_fill(torch.from_numpy(matched)[:, None, :, None], 0.0)
    removed = plans_with_site_inputs(model, store, "agents", removed_bank, np.arange(n), limit=limit)
    moved = displacement(predictions["plan"], removed)
    has_agent = matched.any(1)
    out = attention_stats(attention, matched)
    out.update(token=predictions["token"], scene=np.array([s.scene for s in samples], dtype=np.str_),
               matched=matched.sum(1), removed_m=np.where(has_agent, moved, np.nan), lead_weight=lead_weight)
    return out


def scene_mean_interval(values: np.ndarray, scenes: np.ndarray, replicates: int, seed: int) -> dict:
    """{'value', 'ci'} of the frame mean, with scenes (not frames) resampled by the audit's
    bootstrap (``estimate.ratio`` of the per-scene means weighted by their frame counts): the
    frames of one drive are not independent."""
    names, inverse, counts = np.unique(scenes, return_inverse=True, return_counts=True)
    means = np.bincount(inverse, weights=values, minlength=len(names)) / counts
    est = interval(ratio(means, counts.astype(np.float64)), n_boot=replicates if len(names) > 1 else 0, seed=seed)
    return {"value": est["value"], "ci": [np.nan if c is None else c for c in est["ci"]]}


SUMMARY_KEYS = ("share_matched", "uniform_share", "entropy", "max_weight", "removed_m", "lead_weight")


def summarize_agent_use(arrays: dict, replicates: int = 1000, seed: int = 0) -> dict:
    """{key: {value, ci, frames}} for every key of ``SUMMARY_KEYS`` (NaN frames left out), plus
    frames, frames_with_agent and the mean number of matched agents."""
    scenes = np.asarray(arrays["scene"])
    out = {"frames": int(len(scenes)), "frames_with_agent": int((np.asarray(arrays["matched"]) > 0).sum()),
           "mean_matched": float(np.mean(arrays["matched"])) if len(scenes) else float("nan")}
    for key in SUMMARY_KEYS:
        v = np.asarray(arrays[key], np.float64)
        keep = np.isfinite(v)
        if not keep.any():
            out[key] = {"value": float("nan"), "ci": [float("nan"), float("nan")], "frames": 0}
            continue
        out[key] = {**scene_mean_interval(v[keep], scenes[keep], replicates, seed), "frames": int(keep.sum())}
    return out
