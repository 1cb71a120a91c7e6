"""nuScenes detection mAP and NDS on ego-frame boxes, through the nuscenes-devkit's own code.

The devkit's ``accumulate`` (score-sorted greedy matching by centre distance, precision/recall
interpolated at 101 recall points, TP errors as cumulative means), ``calc_ap``, ``calc_tp``,
``DetectionBox``, ``EvalBoxes``, ``DetectionMetrics`` and the ``detection_cvpr_2019`` config
(distance thresholds 0.5/1/2/4 m, TP errors at 2 m, min recall and precision 0.1, mAP weight 5)
do all the work; this module only turns our arrays into the devkit's boxes and replays the few
lines of ``DetectionEval.evaluate`` that need a ``NuScenes`` object. ``accumulate`` itself (the
matching) runs on arrays, with the same numbers (``detection_accumulate``; the tests hold it to
the devkit's): building one ``DetectionBox`` per box and matching them one by one in Python took
most of the evaluation's time.

Adaptations (documented choices, config fields of ``DetectionMetricConfig``):

* Frame: our boxes are in the ego frame at t=0; we hand them to the devkit as if that frame were
  "global" (translation = (x, y, z), rotation = quaternion of ``yaw`` about +z, size = (w, l, h),
  velocity = (vx, vy), ego_translation = (x, y, z)). Centre distance, yaw difference and velocity
  error are frame-invariant, so nothing changes.
* Range: the devkit keeps boxes whose distance to the ego is below a per-class radius (50/40/30 m)
  and drops boxes without lidar points and bicycles in bike racks, all read from the NuScenes
  database. ``range_filter="perception"`` (default) keeps instead the boxes whose centre lies in
  the perception range (x in [-15, 15], y in [-30, 30] m), the area the world annotates and VAD
  detects; ``"devkit"`` applies the devkit's radii to the ego-frame distance.
* Attributes: world boxes carry none, so the attribute error (AAE) is undefined. We report it
  as NaN and leave it out of NDS, renormalising the weights:
  ``NDS = (5 mAP + sum over ATE, ASE, AOE, AVE of max(0, 1 - err)) / 9``. ``NDS_aae_zero`` is
  what the devkit's ``nd_score`` gives for the same data (the NaN AAE scores 0, out of 10).
* Classes: the devkit averages AP over all ten classes. ``mean_over="present"`` (default)
  averages over the classes that have at least one GT box in the evaluated frames (on nuScenes
  val both agree); ``"all"`` follows the devkit literally (an absent class has AP 0, errors 1).
* At most ``max_boxes_per_sample`` (500, the devkit's limit) predictions per frame are kept, the
  highest scoring ones.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.eval.detection_accumulate import BoxArrays, accumulate
from causalvad.geometry import DETECTION_CLASSES, X_MAX, X_MIN, Y_MAX, Y_MIN

TP_NAMES = {"trans_err": "ATE", "scale_err": "ASE", "orient_err": "AOE", "vel_err": "AVE", "attr_err": "AAE"}


@dataclass
class DetectionMetricConfig:
    config_name: str = "detection_cvpr_2019"   # the devkit's config (thresholds, weights)
    range_filter: str = "perception"           # "perception" (our rectangle) or "devkit" (per-class radius)
    mean_over: str = "present"                 # "present" (classes with GT) or "all" (the devkit's ten)
    max_boxes_per_sample: int = 500            # the devkit's limit per frame
    score_threshold: float = 0.0               # predictions below it are dropped first (0: keep all)


def _in_range(boxes: np.ndarray, labels: np.ndarray, cfg: DetectionMetricConfig, class_range: dict) -> np.ndarray:
    if cfg.range_filter == "perception":
        return (boxes[:, 0] >= X_MIN) & (boxes[:, 0] <= X_MAX) & (boxes[:, 1] >= Y_MIN) & (boxes[:, 1] <= Y_MAX)
    if cfg.range_filter == "devkit":
        radius = np.array([class_range[DETECTION_CLASSES[int(c)]] for c in labels], dtype=float)
        return np.linalg.norm(boxes[:, :2], axis=1) < radius
    raise ValueError(f"detection metric: range_filter {cfg.range_filter!r} is unknown; expected 'perception' or 'devkit'")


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
    from nuscenes.eval.detection.algo import calc_ap, calc_tp  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.eval.detection.config import config_factory  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.eval.detection.constants import TP_METRICS  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.eval.detection.data_classes import DetectionMetrics  # optional: nuscenes-devkit, the [nuscenes] extra

    cfg = config or DetectionMetricConfig()
    if cfg.mean_over not in ("present", "all"):
        raise ValueError(f"detection metric: mean_over {cfg.mean_over!r} is unknown; expected 'present' or 'all'")
    devkit_cfg = config_factory(cfg.config_name)
    if devkit_cfg.dist_fcn != "center_distance":
        raise ValueError(f"detection metric: config {cfg.config_name!r} matches by {devkit_cfg.dist_fcn!r}; "
                         "only center_distance is replayed")
    n_frames = len(gt_samples)
    for name, seq in (("pred_boxes", pred_boxes), ("pred_scores", pred_scores), ("pred_labels", pred_labels),
                      ("pred_velocities", pred_velocities)):
        if len(seq) != n_frames:
            raise ValueError(f"detection metric: {name} has {len(seq)} frames for {n_frames} samples")
    tokens = [s.token for s in gt_samples]
    if len(set(tokens)) != len(tokens):
        raise ValueError("detection metric: sample tokens must be unique")

    gt_parts: tuple = ([], [], [])       # per frame: boxes (n,7), labels (n,), velocities (n,2)
    pred_parts: tuple = ([], [], [], [])  # the same, then scores (n,): in range, descending score, at most the limit
    for i, sample in enumerate(gt_samples):
        boxes = np.asarray(sample.boxes, float).reshape(-1, 7)
        labels = np.asarray(sample.labels, np.int64)
        velocities = np.asarray(sample.velocities, float)
        _check_frame("gt_samples", i, boxes, None, labels, velocities)
        keep = _in_range(boxes, labels, cfg, devkit_cfg.class_range)
        for part, value in zip(gt_parts, (boxes[keep], labels[keep], velocities[keep])):
            part.append(value)

        pb = np.asarray(pred_boxes[i], float).reshape(-1, 7)
        ps = np.asarray(pred_scores[i], float).reshape(-1)
        pl = np.asarray(pred_labels[i], np.int64).reshape(-1)
        pv = np.asarray(pred_velocities[i], float).reshape(-1, 2)
        _check_frame("predictions", i, pb, ps, pl, pv)
        keep = _in_range(pb, pl, cfg, devkit_cfg.class_range) & (ps >= cfg.score_threshold)
        pb, ps, pl, pv = pb[keep], ps[keep], pl[keep], pv[keep]
        order = np.argsort(-ps, kind="stable")[: cfg.max_boxes_per_sample]
        for part, value in zip(pred_parts, (pb[order], pl[order], pv[order], ps[order])):
            part.append(value)
    frames = range(n_frames)
    gt_boxes = BoxArrays.concat(frames, *gt_parts)
    pred_boxes_all = BoxArrays.concat(frames, *pred_parts)
    gt_counts = np.bincount(gt_boxes.labels, minlength=len(DETECTION_CLASSES))

    metrics = DetectionMetrics(devkit_cfg)
    per_class: dict = {}
    for class_name in DETECTION_CLASSES:  # our order; the devkit's config holds the same ten
        entry: dict = {"num_gt": int(gt_counts[DETECTION_CLASSES.index(class_name)])}
        mds = accumulate(gt_boxes, pred_boxes_all, DETECTION_CLASSES.index(class_name), devkit_cfg.dist_ths)
        for dist_th, md in zip(devkit_cfg.dist_ths, mds):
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
