"""Verbatim copies of the perception metrics as they were before vectorising (git HEAD of
causalvad/eval/map_ap.py, causalvad/eval/detection.py and geometry.resample_polyline, module
docstrings dropped): the reference ``test_metrics_vectorised`` holds the new code to. The detection
copy is the devkit route itself (one ``DetectionBox`` per box, the devkit's ``accumulate``).
Do not edit them to follow the new code."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import DETECTION_CLASSES, MAP_CLASSES, X_MAX, X_MIN, Y_MAX, Y_MIN


@dataclass
class MapAPConfig:
    thresholds: tuple = (0.5, 1.0, 1.5)   # chamfer distance, m
    num_sample: int = 100                  # points per polyline after resampling along its length


def chamfer_matrix(pred: np.ndarray, gt: np.ndarray, cutoff: float = np.inf) -> np.ndarray:
    """pred (n,P,2), gt (m,G,2) -> (n,m) symmetric mean chamfer distance (m).

    Pairs whose bounding boxes lie more than ``cutoff`` apart get ``inf`` without being computed:
    a chamfer distance is never below the bounding-box gap, so such a pair can match at no
    threshold up to ``cutoff`` and is never the nearest GT of a prediction that matches (VAD's
    2 m buffer-intersection gate plays the same role)."""
    out = np.full((len(pred), len(gt)), np.inf)
    if len(pred) == 0 or len(gt) == 0:
        return out
    lo_p, hi_p = pred.min(axis=1), pred.max(axis=1)      # (n,2)
    lo_g, hi_g = gt.min(axis=1), gt.max(axis=1)          # (m,2)
    gap = np.maximum(0.0, np.maximum(lo_g[None] - hi_p[:, None], lo_p[:, None] - hi_g[None]))
    near = np.linalg.norm(gap, axis=-1) <= cutoff        # (n,m)
    g_flat = gt.reshape(-1, 2)
    g_sq = (g_flat ** 2).sum(axis=1)
    n_g = gt.shape[1]
    for i in range(len(pred)):  # one prediction at a time keeps memory at m*G*P
        cand = np.flatnonzero(near[i])
        if len(cand) == 0:
            continue
        p = pred[i]
        rows = (cand[:, None] * n_g + np.arange(n_g)[None]).reshape(-1)
        d2 = g_sq[rows][:, None] + (p ** 2).sum(axis=1)[None] - 2.0 * g_flat[rows] @ p.T   # (k*G, P)
        d = np.sqrt(np.maximum(d2, 0.0)).reshape(len(cand), n_g, -1)
        out[i, cand] = (d.min(axis=1).mean(axis=1) + d.min(axis=2).mean(axis=1)) / 2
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
    for i in range(len(mpre) - 1, 0, -1):
        mpre[i - 1] = max(mpre[i - 1], mpre[i])
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def map_ap(pred_polylines: Sequence, pred_scores: Sequence, pred_labels: Sequence,
           gt_samples: Sequence[DrivingSample], config: MapAPConfig | None = None) -> dict:
    """Chamfer AP per class and threshold, and the means.

    Per frame f (in the order of ``gt_samples``): pred_polylines[f] (M,P,2) points (ego frame, m),
    pred_scores[f] (M,), pred_labels[f] (M,) in 0 divider, 1 ped_crossing, 2 boundary.
    Returns {"mAP", "AP": {class: {"0.5", "1.0", "1.5", "mean"}}, "mAP_at": {"0.5", ...},
    "num_gt": {class: n}, "num_pred": {class: n}, "thresholds", "num_frames"}."""
    cfg = config or MapAPConfig()
    n_frames = len(gt_samples)
    for name, seq in (("pred_polylines", pred_polylines), ("pred_scores", pred_scores), ("pred_labels", pred_labels)):
        if len(seq) != n_frames:
            raise ValueError(f"map AP: {name} has {len(seq)} frames for {n_frames} samples")
    keys = [f"{t:g}" if not float(t).is_integer() else f"{t:.1f}" for t in cfg.thresholds]
    # per class and threshold: lists of (scores, tp, fp) over frames
    records = {c: {k: ([], [], []) for k in keys} for c in range(len(MAP_CLASSES))}
    num_gt = np.zeros(len(MAP_CLASSES), int)
    num_pred = np.zeros(len(MAP_CLASSES), int)
    for f, sample in enumerate(gt_samples):
        lines = np.asarray(pred_polylines[f], dtype=np.float64)
        scores = np.asarray(pred_scores[f], dtype=np.float64).reshape(-1)
        labels = np.asarray(pred_labels[f], dtype=np.int64).reshape(-1)
        if len(lines) and (lines.ndim != 3 or lines.shape[2] != 2):
            raise ValueError(f"map AP: pred_polylines[{f}] must be (M,P,2), got {lines.shape}")
        if not (len(lines) == len(scores) == len(labels)):
            raise ValueError(f"map AP: frame {f} has {len(lines)} polylines, {len(scores)} scores, {len(labels)} labels")
        for c in range(len(MAP_CLASSES)):
            pred_c = [resample_polyline(p, cfg.num_sample) for p in lines[labels == c]]
            gt_c = [resample_polyline(p, cfg.num_sample) for p in sample.map_polylines[sample.map_labels == c]]
            pred_c = np.stack(pred_c) if pred_c else np.zeros((0, cfg.num_sample, 2))
            gt_c = np.stack(gt_c) if gt_c else np.zeros((0, cfg.num_sample, 2))
            scores_c = scores[labels == c]
            num_gt[c] += len(gt_c)
            num_pred[c] += len(pred_c)
            distances = chamfer_matrix(pred_c, gt_c, cutoff=max(cfg.thresholds))
            for key, th in zip(keys, cfg.thresholds):
                tp, fp = match_frame(distances, scores_c, th)
                records[c][key][0].append(scores_c)
                records[c][key][1].append(tp)
                records[c][key][2].append(fp)

    ap: dict = {}
    for c, name in enumerate(MAP_CLASSES):
        ap[name] = {}
        for key in keys:
            scores = np.concatenate(records[c][key][0]) if n_frames else np.zeros(0)
            tp = np.concatenate(records[c][key][1]) if n_frames else np.zeros(0)
            fp = np.concatenate(records[c][key][2]) if n_frames else np.zeros(0)
            order = np.argsort(-scores, kind="stable")
            tp, fp = np.cumsum(tp[order]), np.cumsum(fp[order])
            eps = np.finfo(np.float32).eps
            recalls = tp / max(num_gt[c], eps)
            precisions = tp / np.maximum(tp + fp, eps)
            ap[name][key] = average_precision_area(recalls, precisions)
        ap[name]["mean"] = float(np.mean([ap[name][k] for k in keys]))
    present = [name for c, name in enumerate(MAP_CLASSES) if num_gt[c] > 0]
    map_at = {k: float(np.mean([ap[n][k] for n in present])) if present else 0.0 for k in keys}
    return {
        "mAP": float(np.mean(list(map_at.values()))),
        "AP": ap,
        "mAP_at": map_at,
        "num_gt": {n: int(num_gt[c]) for c, n in enumerate(MAP_CLASSES)},
        "num_pred": {n: int(num_pred[c]) for c, n in enumerate(MAP_CLASSES)},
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


def resample_polyline(points: np.ndarray, num: int | None = None, spacing: float | None = None) -> np.ndarray:
    """(P,2) m -> points evenly spaced along the polyline's length: ``num`` of them, or one every
    ``spacing`` metres (repeated points are dropped first; a degenerate line repeats its point)."""
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    if len(points) < 2:
        n = num or 2
        return np.repeat(points[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if num is None:
        num = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    targets = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(targets, s, points[:, 0]), np.interp(targets, s, points[:, 1])], axis=1)


# ---------------------------------------------------------------- detection (HEAD)

TP_NAMES = {"trans_err": "ATE", "scale_err": "ASE", "orient_err": "AOE", "vel_err": "AVE", "attr_err": "AAE"}


@dataclass
class DetectionMetricConfig:
    config_name: str = "detection_cvpr_2019"   # the devkit's config (thresholds, weights)
    range_filter: str = "perception"           # "perception" (our rectangle) or "devkit" (per-class radius)
    mean_over: str = "present"                 # "present" (classes with GT) or "all" (the devkit's ten)
    max_boxes_per_sample: int = 500            # the devkit's limit per frame
    score_threshold: float = 0.0               # predictions below it are dropped first (0: keep all)


def _quaternion_z(yaw: float) -> tuple[float, float, float, float]:
    """Rotation by ``yaw`` about +z as a (w, x, y, z) quaternion (the devkit's order)."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def _in_range(boxes: np.ndarray, labels: np.ndarray, cfg: DetectionMetricConfig, class_range: dict) -> np.ndarray:
    if cfg.range_filter == "perception":
        return (boxes[:, 0] >= X_MIN) & (boxes[:, 0] <= X_MAX) & (boxes[:, 1] >= Y_MIN) & (boxes[:, 1] <= Y_MAX)
    if cfg.range_filter == "devkit":
        radius = np.array([class_range[DETECTION_CLASSES[int(c)]] for c in labels], dtype=float)
        return np.linalg.norm(boxes[:, :2], axis=1) < radius
    raise ValueError(f"detection metric: range_filter {cfg.range_filter!r} is unknown; expected 'perception' or 'devkit'")


def _to_boxes(token: str, boxes, labels, velocities, scores=None):
    from nuscenes.eval.detection.data_classes import DetectionBox

    out = []
    for i in range(len(boxes)):
        x, y, z, w, l, h, yaw = (float(v) for v in boxes[i])
        kwargs = {}
        if scores is not None:
            kwargs["detection_score"] = float(scores[i])
        out.append(DetectionBox(
            sample_token=token, translation=(x, y, z), size=(w, l, h), rotation=_quaternion_z(yaw),
            velocity=(float(velocities[i][0]), float(velocities[i][1])), ego_translation=(x, y, z),
            detection_name=DETECTION_CLASSES[int(labels[i])], **kwargs))
    return out


def _check_frame(name: str, i: int, boxes, scores, labels, velocities) -> None:
    n = len(boxes)
    if boxes.shape != (n, 7):
        raise ValueError(f"detection metric: {name}[{i}] boxes must be (N,7) x,y,z,w,l,h,yaw, got {boxes.shape}")
    for field, value, shape in (("scores", scores, (n,)), ("labels", labels, (n,)), ("velocities", velocities, (n, 2))):
        if value is not None and value.shape != shape:
            raise ValueError(f"detection metric: {name}[{i}] {field} must have shape {shape}, got {value.shape}")
    if n and (np.any(boxes[:, 3:6] <= 0) or not np.all(np.isfinite(boxes))):
        raise ValueError(f"detection metric: {name}[{i}] boxes need finite values and sizes (w, l, h) > 0")
    if n and (labels.min() < 0 or labels.max() >= len(DETECTION_CLASSES)):
        raise ValueError(f"detection metric: {name}[{i}] labels must lie in 0..{len(DETECTION_CLASSES) - 1}")


def detection_metrics(pred_boxes: Sequence, pred_scores: Sequence, pred_labels: Sequence, pred_velocities: Sequence,
                      gt_samples: Sequence[DrivingSample], config: DetectionMetricConfig | None = None) -> dict:
    """mAP, NDS, TP errors and per-class AP.

    Per frame f (in the order of ``gt_samples``): pred_boxes[f] (M,7) x, y, z, w, l, h, yaw (ego frame,
    m, rad), pred_scores[f] (M,), pred_labels[f] (M,) int in the 10-class order, pred_velocities[f]
    (M,2) m/s. Returns {"mAP", "NDS", "NDS_aae_zero", "tp_errors": {ATE, ASE, AOE, AVE, AAE},
    "per_class": {class: {"AP", "AP@0.5", ..., "ATE", ...}}, "classes", "num_frames", ...}."""
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.constants import TP_METRICS
    from nuscenes.eval.detection.data_classes import DetectionMetrics

    cfg = config or DetectionMetricConfig()
    if cfg.mean_over not in ("present", "all"):
        raise ValueError(f"detection metric: mean_over {cfg.mean_over!r} is unknown; expected 'present' or 'all'")
    devkit_cfg = config_factory(cfg.config_name)
    n_frames = len(gt_samples)
    for name, seq in (("pred_boxes", pred_boxes), ("pred_scores", pred_scores), ("pred_labels", pred_labels),
                      ("pred_velocities", pred_velocities)):
        if len(seq) != n_frames:
            raise ValueError(f"detection metric: {name} has {len(seq)} frames for {n_frames} samples")
    tokens = [s.token for s in gt_samples]
    if len(set(tokens)) != len(tokens):
        raise ValueError("detection metric: sample tokens must be unique")

    gt_eval, pred_eval = EvalBoxes(), EvalBoxes()
    gt_counts = np.zeros(len(DETECTION_CLASSES), int)
    for i, sample in enumerate(gt_samples):
        boxes = np.asarray(sample.boxes, float).reshape(-1, 7)
        labels = np.asarray(sample.labels, np.int64)
        _check_frame("gt_samples", i, boxes, None, labels, np.asarray(sample.velocities, float))
        keep = _in_range(boxes, labels, cfg, devkit_cfg.class_range)
        gt_eval.add_boxes(sample.token, _to_boxes(sample.token, boxes[keep], labels[keep], sample.velocities[keep]))
        np.add.at(gt_counts, labels[keep], 1)

        pb = np.asarray(pred_boxes[i], float).reshape(-1, 7)
        ps = np.asarray(pred_scores[i], float).reshape(-1)
        pl = np.asarray(pred_labels[i], np.int64).reshape(-1)
        pv = np.asarray(pred_velocities[i], float).reshape(-1, 2)
        _check_frame("predictions", i, pb, ps, pl, pv)
        keep = _in_range(pb, pl, cfg, devkit_cfg.class_range) & (ps >= cfg.score_threshold)
        pb, ps, pl, pv = pb[keep], ps[keep], pl[keep], pv[keep]
        order = np.argsort(-ps, kind="stable")[: cfg.max_boxes_per_sample]
        pred_eval.add_boxes(sample.token, _to_boxes(sample.token, pb[order], pl[order], pv[order], ps[order]))

    metrics = DetectionMetrics(devkit_cfg)
    per_class: dict = {}
    for class_name in DETECTION_CLASSES:  # our order; the devkit's config holds the same ten
        entry: dict = {"num_gt": int(gt_counts[DETECTION_CLASSES.index(class_name)])}
        for dist_th in devkit_cfg.dist_ths:
            md = accumulate(gt_eval, pred_eval, class_name, devkit_cfg.dist_fcn_callable, dist_th)
            ap = calc_ap(md, devkit_cfg.min_recall, devkit_cfg.min_precision)
            metrics.add_label_ap(class_name, dist_th, ap)
            entry[f"AP@{dist_th}"] = ap
            if dist_th == devkit_cfg.dist_th_tp:
                md_tp = md
        for metric_name in TP_METRICS:
            # the devkit's exclusions (DetectionEval.evaluate), plus AAE everywhere: no attributes here
            if metric_name == "attr_err":
                tp = np.nan
            elif class_name == "traffic_cone" and metric_name in ("vel_err", "orient_err"):
                tp = np.nan
            elif class_name == "barrier" and metric_name == "vel_err":
                tp = np.nan
            else:
                tp = calc_tp(md_tp, devkit_cfg.min_recall, metric_name)
            metrics.add_label_tp(class_name, metric_name, tp)
            entry[TP_NAMES[metric_name]] = float(tp)
        entry["AP"] = float(np.mean([entry[f"AP@{d}"] for d in devkit_cfg.dist_ths]))
        per_class[class_name] = entry

    if cfg.mean_over == "present":
        classes = [c for c in DETECTION_CLASSES if per_class[c]["num_gt"] > 0]
    else:
        classes = list(DETECTION_CLASSES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmean over the all-NaN AAE column
        if cfg.mean_over == "all":
            mean_ap = metrics.mean_ap
            tp_errors = {TP_NAMES[k]: v for k, v in metrics.tp_errors.items()}
            nds_aae_zero = metrics.nd_score
        else:
            mean_ap = float(np.mean([per_class[c]["AP"] for c in classes])) if classes else 0.0
            tp_errors = {TP_NAMES[m]: float(np.nanmean([per_class[c][TP_NAMES[m]] for c in classes])) if classes else 1.0
                         for m in TP_METRICS}
            scores = [max(0.0, 1.0 - tp_errors[TP_NAMES[m]]) for m in TP_METRICS]  # the devkit: max(0, nan) -> 0
            nds_aae_zero = (devkit_cfg.mean_ap_weight * mean_ap + sum(scores)) / (devkit_cfg.mean_ap_weight + len(TP_METRICS))
    defined = [m for m in TP_METRICS if m != "attr_err"]
    tp_scores = [max(0.0, 1.0 - tp_errors[TP_NAMES[m]]) if np.isfinite(tp_errors[TP_NAMES[m]]) else 0.0 for m in defined]
    nds = (devkit_cfg.mean_ap_weight * mean_ap + sum(tp_scores)) / (devkit_cfg.mean_ap_weight + len(defined))
    return {
        "mAP": float(mean_ap),
        "NDS": float(nds),
        "NDS_aae_zero": float(nds_aae_zero),
        "tp_errors": {k: float(v) for k, v in tp_errors.items()},
        "per_class": per_class,
        "classes": classes,
        "num_frames": n_frames,
        "range_filter": cfg.range_filter,
        "mean_over": cfg.mean_over,
        "devkit_config": cfg.config_name,
    }


def top_k_per_frame(scores: np.ndarray, k: int) -> list[np.ndarray]:
    """Indices of the k highest scores of every frame: scores (F,Q) -> F arrays (descending score)."""
    scores = np.asarray(scores)
    return [np.argsort(-s, kind="stable")[:k] if k > 0 else np.argsort(-s, kind="stable") for s in scores]


def detection_metrics_from_predictions(predictions, gt_samples: Sequence[DrivingSample], max_per_frame: int = 100,
                                       config: DetectionMetricConfig | None = None) -> dict:
    """``detection_metrics`` on batched model outputs (the ``predict`` arrays, one row per sample).

    predictions: mapping with det_boxes (F,Q,7), det_scores (F,Q), det_labels (F,Q), det_velocities
    (F,Q,2). Per frame the ``max_per_frame`` highest-scoring queries are kept (VAD's box coder keeps
    100; it ranks every (query, class) pair, we rank each query by its best class)."""
    keep = top_k_per_frame(predictions["det_scores"], max_per_frame)
    pick = lambda key: [np.asarray(predictions[key][f])[keep[f]] for f in range(len(keep))]  # noqa: E731
    return detection_metrics(pick("det_boxes"), pick("det_scores"), pick("det_labels"), pick("det_velocities"),
                             gt_samples, config)
