"""Vectorized-map AP by chamfer distance at 0.5 / 1.0 / 1.5 m, as MapTR and VAD compute it.

Facts followed (hustvl/VAD ``datasets/map_utils``: ``get_cls_results``, ``custom_tpfp_gen``,
``custom_polyline_score``, ``average_precision``, ``eval_map``):

* Every GT and predicted polyline is resampled to 100 points evenly spaced along its length
  (VAD's ``eval_use_same_gt_sample_num_flag=True``; ``num_sample`` here).
* Chamfer distance between a prediction P and a GT G: the mean over P's points of the distance
  to the nearest point of G and the mean over G's points of the distance to the nearest of P,
  averaged: ``(mean_p min_g |p - g| + mean_g min_p |p - g|) / 2`` (m).
  VAD only computes it when the two lines, buffered by 2 m, intersect (else "-100"); at
  thresholds up to 1.5 m that gate never changes a match (a chamfer distance <= 1.5 m implies two
  points closer than 4 m). We skip instead the pairs whose bounding boxes are farther apart than
  the largest threshold, which changes no match either (see ``chamfer_matrix``), and when scoring
  also those whose cheap lower bound (points to the other line's bounding box) already exceeds it.
* Computation (same numbers as the per-frame loops it replaced; tests/test_metrics_vectorised.py):
  all polylines of a run of frames are resampled in one array operation
  (``geometry.resample_polylines``), chamfer distances are computed for the listed pairs in small
  batches (``chamfer_pairs``), and the greedy matching, which never falls back to a second GT, is
  a sort: a prediction is a TP when it is the highest-ranked one within the threshold of its
  nearest GT (``map_matches``).
* Per frame and class, predictions in descending score order each take their *nearest* GT; a
  prediction is a TP when that distance is within the threshold and that GT is not yet taken,
  otherwise an FP (no fall-back to the second nearest GT). A frame with no GT of the class makes
  every prediction of it an FP.
* Per class, over all frames: detections sorted by score, cumulative TP/FP, recall = TP / #GT,
  precision = TP / (TP + FP); AP = area under the precision envelope (VOC "area" mode: precision
  made monotonically non-increasing, summed over recall steps).
* mAP at a threshold = mean over classes with at least one GT; reported per threshold, per class
  (mean over thresholds) and overall (mean over thresholds of the per-threshold mAP).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import MAP_CLASSES, resample_polylines


@dataclass
class MapAPConfig:
    thresholds: tuple = (0.5, 1.0, 1.5)   # chamfer distance, m
    num_sample: int = 100                  # points per polyline after resampling along its length


PAIR_CHUNK = 16           # (prediction, GT) pairs per chamfer batch: 16 * 100 * 100 float64 = 1.3 MB (cache-sized)
LINE_CHUNK = 8192         # polylines (predicted + GT) scored together: 8192 * 100 * 2 float64 = 13 MB resampled
RESAMPLE_CHUNK = 2048     # polylines per resample_polylines call


def chamfer_pairs(pred: np.ndarray, gt: np.ndarray, pred_index: np.ndarray, gt_index: np.ndarray,
                  chunk: int | None = None) -> np.ndarray:
    """Chamfer distance of listed pairs: pred (n,P,2), gt (m,G,2) m, pred_index / gt_index (K,) int
    -> (K,) ``(mean_p min_g |p - g| + mean_g min_p |p - g|) / 2`` (m).

    The squared distances are ``|g|^2 + |p|^2 - 2 g.p`` with ``g.p`` from one BLAS product per pair
    (the arithmetic ``chamfer_matrix`` always used, so the numbers do not move); the square root
    is taken after the minimum (it is monotone, so the result is the same). Pairs go ``chunk``
    (default ``PAIR_CHUNK``) at a time: memory ``chunk * G * P`` floats."""
    chunk = chunk or PAIR_CHUNK
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    pred_index = np.asarray(pred_index, dtype=np.int64)
    gt_index = np.asarray(gt_index, dtype=np.int64)
    out = np.empty(len(pred_index))
    if len(pred_index) == 0:
        return out
    p_sq = (pred ** 2).sum(axis=2)      # (n,P)
    g_sq = (gt ** 2).sum(axis=2)        # (m,G)
    g2 = 2.0 * gt
    for lo in range(0, len(pred_index), chunk):
        i, j = pred_index[lo:lo + chunk], gt_index[lo:lo + chunk]
        d2 = g_sq[j][:, :, None] + p_sq[i][:, None, :]                 # (k,G,P)
        d2 -= np.matmul(g2[j], pred[i].transpose(0, 2, 1))
        to_gt = np.sqrt(np.maximum(d2.min(axis=1), 0.0))               # (k,P) each predicted point
        to_pred = np.sqrt(np.maximum(d2.min(axis=2), 0.0))             # (k,G) each GT point
        out[lo:lo + chunk] = (to_gt.mean(axis=1) + to_pred.mean(axis=1)) / 2
    return out


@dataclass
class _Lines:
    """Resampled polylines split by coordinate: x, y (n,P) m each, contiguous, and their bounding
    boxes lo, hi (n,2) m."""
    x: np.ndarray
    y: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, lines: np.ndarray) -> "_Lines":
        x, y = np.ascontiguousarray(lines[:, :, 0]), np.ascontiguousarray(lines[:, :, 1])
        if len(lines) == 0:
            return cls(x, y, np.zeros((0, 2)), np.zeros((0, 2)))
        return cls(x, y, np.stack([x.min(axis=1), y.min(axis=1)], axis=1), np.stack([x.max(axis=1), y.max(axis=1)], axis=1))


def _chamfer_lower_bound(pred: _Lines, gt: _Lines, pred_index: np.ndarray, gt_index: np.ndarray,
                         chunk: int = 2048) -> np.ndarray:
    """A bound below ``chamfer_pairs`` at a fiftieth of its cost: each point's distance to the other
    line's bounding box instead of to its nearest point (m). Indices (K,) into pred / gt -> (K,)."""
    def mean_to_box(points, lo, hi):  # points: x, y (k,Q); box corners (k,2) -> (k,)
        sq = 0.0
        for d in range(2):
            gap = np.maximum(lo[:, d:d + 1] - points[d], points[d] - hi[:, d:d + 1])
            np.maximum(gap, 0.0, out=gap)
            sq = sq + gap * gap
        return np.sqrt(sq).mean(axis=1)

    out = np.empty(len(pred_index))
    for lo in range(0, len(pred_index), chunk):
        i, j = pred_index[lo:lo + chunk], gt_index[lo:lo + chunk]
        out[lo:lo + chunk] = (mean_to_box((pred.x[i], pred.y[i]), gt.lo[j], gt.hi[j])
                              + mean_to_box((gt.x[j], gt.y[j]), pred.lo[i], pred.hi[i])) / 2
    return out


def _bbox_near(lo_p: np.ndarray, hi_p: np.ndarray, lo_g: np.ndarray, hi_g: np.ndarray, cutoff: float) -> np.ndarray:
    """Bounding boxes (...,2) (min and max corner, m) -> (...) whether their gap is <= cutoff (m)."""
    gap = np.maximum(0.0, np.maximum(lo_g - hi_p, lo_p - hi_g))
    return np.linalg.norm(gap, axis=-1) <= cutoff


def chamfer_matrix(pred: np.ndarray, gt: np.ndarray, cutoff: float = np.inf) -> np.ndarray:
    """pred (n,P,2), gt (m,G,2) -> (n,m) symmetric mean chamfer distance (m).

    Pairs whose bounding boxes lie more than ``cutoff`` apart get ``inf`` without being computed:
    a chamfer distance is never below the bounding-box gap, so such a pair can match at no
    threshold up to ``cutoff`` and is never the nearest GT of a prediction that matches (VAD's
    2 m buffer-intersection gate plays the same role)."""
    out = np.full((len(pred), len(gt)), np.inf)
    if len(pred) == 0 or len(gt) == 0:
        return out
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    near = _bbox_near(pred.min(axis=1)[:, None], pred.max(axis=1)[:, None],
                      gt.min(axis=1)[None], gt.max(axis=1)[None], cutoff)      # (n,m)
    i, j = np.nonzero(near)
    out[i, j] = chamfer_pairs(pred, gt, i, j)
    return out


def match_frame(distances: np.ndarray, scores: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """MapTR's greedy matching in one frame: distances (n,m), scores (n,) -> tp (n,), fp (n,) in input order."""
    n, m = distances.shape
    tp = np.zeros(n)
    fp = np.zeros(n)
    if m == 0:
        fp[:] = 1
        return tp, fp
    nearest = distances.argmin(axis=1)
    nearest_d = distances.min(axis=1)
    taken = np.zeros(m, bool)
    for i in np.argsort(-scores, kind="stable"):
        if nearest_d[i] <= threshold and not taken[nearest[i]]:
            taken[nearest[i]] = True
            tp[i] = 1
        else:
            fp[i] = 1
    return tp, fp


def average_precision_area(recalls: np.ndarray, precisions: np.ndarray) -> float:
    """VOC 'area' AP: area under the monotone precision envelope."""
    mrec = np.concatenate([[0.0], recalls, [1.0]])
    mpre = np.concatenate([[0.0], precisions, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


@dataclass
class MapFrame:
    """One frame's inputs: lines (M,P,2) m, scores (M,), labels (M,) predicted; gt_lines (K,G,2) m,
    gt_labels (K,) from the sample (labels outside 0..2 are ignored)."""
    lines: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    gt_lines: np.ndarray
    gt_labels: np.ndarray


@dataclass
class MapMatches:
    """Every prediction with a class in 0..2, frames in order and each frame's in input order:
    labels (N,), scores (N,), tp (T,N) bool per threshold (an FP otherwise); num_gt (3,) per class."""
    labels: np.ndarray
    scores: np.ndarray
    tp: np.ndarray
    num_gt: np.ndarray


def _resample_all(lines: list, num: int) -> np.ndarray:
    """Polylines given as a list of (k_i,P_i,2) arrays -> (sum k_i, num, 2), resampled in their order
    (``resample_polylines`` on each group of equal P)."""
    counts = [len(a) for a in lines]
    out = np.zeros((sum(counts), num, 2))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    by_points: dict = {}
    for k, a in enumerate(lines):
        if len(a):
            by_points.setdefault(a.shape[1], []).append(k)
    for group in by_points.values():
        rows = np.concatenate([np.arange(offsets[k], offsets[k + 1]) for k in group])
        points = np.concatenate([lines[k] for k in group])
        for lo in range(0, len(rows), RESAMPLE_CHUNK):
            out[rows[lo:lo + RESAMPLE_CHUNK]] = resample_polylines(points[lo:lo + RESAMPLE_CHUNK], num)
    return out


def _frame_chunks(frames: Sequence[MapFrame], budget: int):
    """Consecutive runs of frames holding at most ``budget`` polylines (predicted + GT) each, as ranges."""
    lo, size = 0, 0
    for f, fr in enumerate(frames):
        n = len(fr.lines) + len(fr.gt_lines)
        if size and size + n > budget:
            yield range(lo, f)
            lo, size = f, 0
        size += n
    if lo < len(frames):
        yield range(lo, len(frames))


def _chunk_matches(frames: Sequence[MapFrame], thresholds, num_sample: int, cutoff: float):
    """``map_matches`` on a few frames: (labels (N,), scores (N,), tp (T,N), num_gt (3,))."""
    n_cls = len(MAP_CLASSES)
    p_sel = [(fr.labels >= 0) & (fr.labels < n_cls) for fr in frames]
    g_sel = [(fr.gt_labels >= 0) & (fr.gt_labels < n_cls) for fr in frames]
    pred = _resample_all([fr.lines[m] if len(fr.lines) else fr.lines.reshape(0, 1, 2) for fr, m in zip(frames, p_sel)], num_sample)
    gt = _resample_all([fr.gt_lines[m] if len(fr.gt_lines) else fr.gt_lines.reshape(0, 1, 2) for fr, m in zip(frames, g_sel)], num_sample)
    p_frame = np.repeat(np.arange(len(frames)), [int(m.sum()) for m in p_sel])
    g_frame = np.repeat(np.arange(len(frames)), [int(m.sum()) for m in g_sel])
    p_label = np.concatenate([fr.labels[m] for fr, m in zip(frames, p_sel)]).astype(np.int64)
    g_label = np.concatenate([fr.gt_labels[m] for fr, m in zip(frames, g_sel)]).astype(np.int64)
    p_score = np.concatenate([fr.scores[m] for fr, m in zip(frames, p_sel)]).astype(np.float64)
    num_gt = np.bincount(g_label, minlength=n_cls)

    # every (prediction, GT) pair of the same frame and class; a prediction's pairs in GT order
    g_key = g_frame * n_cls + g_label
    g_order = np.argsort(g_key, kind="stable")
    p_key = p_frame * n_cls + p_label
    start = np.searchsorted(g_key[g_order], p_key, side="left")
    count = np.searchsorted(g_key[g_order], p_key, side="right") - start
    pair_p = np.repeat(np.arange(len(p_key)), count)
    pair_g = g_order[np.repeat(start, count) + np.arange(len(pair_p)) - np.repeat(np.cumsum(count) - count, count)]
    pred_l, gt_l = _Lines.of(pred), _Lines.of(gt)
    near = _bbox_near(pred_l.lo[pair_p], pred_l.hi[pair_p], gt_l.lo[pair_g], gt_l.hi[pair_g], cutoff)
    pair_p, pair_g = pair_p[near], pair_g[near]
    if np.isfinite(cutoff) and len(pair_p):
        # pairs surely farther than the cutoff can match at no threshold and are nobody's nearest GT
        # among those that match; the margin covers the rounding of chamfer_pairs (|g|^2 + |p|^2 - 2 g.p)
        scale = max(-pred_l.lo.min(), pred_l.hi.max(), -gt_l.lo.min(), gt_l.hi.max())
        close = _chamfer_lower_bound(pred_l, gt_l, pair_p, pair_g) <= cutoff + 1e-3 + 1e-7 * scale
        pair_p, pair_g = pair_p[close], pair_g[close]
    dist = chamfer_pairs(pred, gt, pair_p, pair_g)

    # each prediction's nearest GT: the first smallest distance of its row (NaN wins, as in argmin)
    nearest_d = np.full(len(p_key), np.inf)
    nearest = np.full(len(p_key), -1)
    if len(dist):
        seg_start = np.flatnonzero(np.concatenate([[True], pair_p[1:] != pair_p[:-1]]))
        seg_of_pair = np.cumsum(np.concatenate([[True], pair_p[1:] != pair_p[:-1]])) - 1
        mins = np.minimum.reduceat(dist, seg_start)
        nearest_d[pair_p[seg_start]] = mins
        hit = np.flatnonzero(dist == mins[seg_of_pair])
        segs, first = np.unique(seg_of_pair[hit], return_index=True)
        nearest[pair_p[seg_start[segs]]] = pair_g[hit[first]]

    # greedy in descending score per frame and class: a prediction within the threshold of its
    # nearest GT is a TP when it is the first such one of that GT (no fall-back to another GT)
    order = np.lexsort((-p_score, p_label, p_frame))
    tp = np.zeros((len(thresholds), len(p_key)), bool)
    for t, th in enumerate(thresholds):
        cand = order[nearest_d[order] <= th]
        _, first = np.unique(nearest[cand], return_index=True)
        tp[t, cand[first]] = True
    return p_label, p_score, tp, num_gt


def map_matches(frames: Sequence[MapFrame], thresholds, num_sample: int = 100, cutoff: float = np.inf,
                line_chunk: int | None = None) -> MapMatches:
    """MapTR's per-frame greedy matching (see the module docstring) of all frames, vectorised:
    polylines resampled to ``num_sample`` points, chamfer distances (m) of the pairs whose bounding
    boxes are within ``cutoff`` m, frames taken ``line_chunk`` (default ``LINE_CHUNK``) polylines at a time."""
    line_chunk = line_chunk or LINE_CHUNK
    parts = [_chunk_matches([frames[f] for f in run], thresholds, num_sample, cutoff)
             for run in _frame_chunks(frames, line_chunk)]
    if not parts:
        return MapMatches(np.zeros(0, np.int64), np.zeros(0), np.zeros((len(thresholds), 0), bool),
                          np.zeros(len(MAP_CLASSES), np.int64))
    return MapMatches(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                      np.concatenate([p[2] for p in parts], axis=1), np.sum([p[3] for p in parts], axis=0))


def map_ap(pred_polylines: Sequence, pred_scores: Sequence, pred_labels: Sequence,
           gt_samples: Sequence[DrivingSample], config: MapAPConfig | None = None) -> dict:
    """Chamfer AP per class and threshold, and the means.

    Per frame f (in the order of ``gt_samples``): pred_polylines[f] (M,P,2) points (ego frame, m),
    pred_scores[f] (M,), pred_labels[f] (M,) in 0 divider, 1 ped_crossing, 2 boundary.
    Returns {"mAP", "AP": {class: {"0.5", "1.0", "1.5", "mean"}}, "mAP_at": {"0.5", ...},
    "num_gt": {class: n}, "num_pred": {class: n}, "thresholds", "num_frames"}.

    Frames are scored ``LINE_CHUNK`` polylines at a time (``map_matches``); memory does not grow
    with the split."""
    cfg = config or MapAPConfig()
    n_frames = len(gt_samples)
    for name, seq in (("pred_polylines", pred_polylines), ("pred_scores", pred_scores), ("pred_labels", pred_labels)):
        if len(seq) != n_frames:
            raise ValueError(f"map AP: {name} has {len(seq)} frames for {n_frames} samples")
    keys = [f"{t:g}" if not float(t).is_integer() else f"{t:.1f}" for t in cfg.thresholds]
    frames = []
    for f, sample in enumerate(gt_samples):
        lines = np.asarray(pred_polylines[f], dtype=np.float64)
        scores = np.asarray(pred_scores[f], dtype=np.float64).reshape(-1)
        labels = np.asarray(pred_labels[f], dtype=np.int64).reshape(-1)
        if len(lines) and (lines.ndim != 3 or lines.shape[2] != 2):
            raise ValueError(f"map AP: pred_polylines[{f}] must be (M,P,2), got {lines.shape}")
        if not (len(lines) == len(scores) == len(labels)):
            raise ValueError(f"map AP: frame {f} has {len(lines)} polylines, {len(scores)} scores, {len(labels)} labels")
        frames.append(MapFrame(lines, scores, labels, np.asarray(sample.map_polylines, dtype=np.float64),
                               np.asarray(sample.map_labels, dtype=np.int64).reshape(-1)))
    matches = map_matches(frames, cfg.thresholds, cfg.num_sample, cutoff=max(cfg.thresholds))

    ap: dict = {}
    eps = np.finfo(np.float32).eps
    for c, name in enumerate(MAP_CLASSES):
        ap[name] = {}
        scores = matches.scores[matches.labels == c]
        order = np.argsort(-scores, kind="stable")
        for t, key in enumerate(keys):
            tp = matches.tp[t][matches.labels == c].astype(np.float64)
            tp, fp = np.cumsum(tp[order]), np.cumsum(1.0 - tp[order])
            recalls = tp / max(matches.num_gt[c], eps)
            precisions = tp / np.maximum(tp + fp, eps)
            ap[name][key] = average_precision_area(recalls, precisions)
        ap[name]["mean"] = float(np.mean([ap[name][k] for k in keys]))
    present = [name for c, name in enumerate(MAP_CLASSES) if matches.num_gt[c] > 0]
    map_at = {k: float(np.mean([ap[n][k] for n in present])) if present else 0.0 for k in keys}
    return {
        "mAP": float(np.mean(list(map_at.values()))),
        "AP": ap,
        "mAP_at": map_at,
        "num_gt": {n: int(matches.num_gt[c]) for c, n in enumerate(MAP_CLASSES)},
        "num_pred": {n: int((matches.labels == c).sum()) for c, n in enumerate(MAP_CLASSES)},
        "thresholds": list(cfg.thresholds),
        "num_frames": n_frames,
    }


def map_ap_from_predictions(predictions, gt_samples: Sequence[DrivingSample], max_per_frame: int = 50,
                            config: MapAPConfig | None = None) -> dict:
    """``map_ap`` on batched model outputs: map_polylines (F,M,P,2), map_scores (F,M), map_labels (F,M).

    Per frame the ``max_per_frame`` highest-scoring elements are kept (VAD's map coder keeps 50;
    it ranks every (element, class) pair, we rank each element by its best class)."""
    keep = []
    for s in np.asarray(predictions["map_scores"]):
        order = np.argsort(-s, kind="stable")
        keep.append(order[:max_per_frame] if max_per_frame > 0 else order)
    pick = lambda key: [np.asarray(predictions[key][f])[keep[f]] for f in range(len(keep))]  # noqa: E731
    return map_ap(pick("map_polylines"), pick("map_scores"), pick("map_labels"), gt_samples, config)
