"""The nuscenes-devkit's ``accumulate`` (``nuscenes.eval.detection.algo``) replayed on arrays.

``detection_metrics`` used to build one devkit ``DetectionBox`` per box and call the devkit's
``accumulate`` once per class and distance threshold; both walk every box in Python. This module
gives the same ``DetectionMetricData`` (the same numbers) from flat arrays, every threshold of a
class in one pass, and leaves ``calc_ap`` / ``calc_tp`` to the devkit. What it replays:

* Predictions of the class in the devkit's order: descending score, ties broken by the *later*
  box first (``sorted((score, index))[::-1]``), boxes indexed frame by frame as they were added.
* Per frame, greedy matching in that order by centre distance (xy, m): each prediction takes the
  nearest GT of its class and frame *not yet taken* (the first of equal distances), a match when
  that distance is strictly below the threshold. A frame's matches depend only on its own boxes,
  so frames run side by side: step r matches the r-th prediction of every frame at once.
* For each match: ``trans_err`` the centre distance, ``vel_err`` |v_pred - v_gt| (m/s),
  ``scale_err`` 1 - IoU of the aligned boxes, ``orient_err`` the yaw difference (period pi for
  barriers, 2 pi otherwise) with yaws read back from the quaternions as the devkit does,
  ``attr_err`` NaN (no attributes). Then the devkit's own cumulative sums, 101-point recall
  interpolation and cumulative means, line for line.

Only ``center_distance`` (the ``detection_cvpr_2019`` config) is replayed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from causalvad.geometry import DETECTION_CLASSES

MATCH_CHUNK = 16384   # predictions matched together: their (n, GT per frame) distance matrix bounds memory


@dataclass
class BoxArrays:
    """Boxes of all frames, frame by frame in the devkit's order: frame (N,) int index of the sample
    (non-decreasing), boxes (N,7) x, y, z, w, l, h, yaw (m, rad), labels (N,) int, velocities (N,2)
    m/s, scores (N,) (predictions; None for GT)."""
    frame: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    velocities: np.ndarray
    scores: np.ndarray | None = None

    @classmethod
    def concat(cls, frames: Sequence[int], boxes: Sequence, labels: Sequence, velocities: Sequence,
               scores: Sequence | None = None) -> "BoxArrays":
        """Per-frame arrays (lists over frames, in order) -> one ``BoxArrays``."""
        counts = [len(b) for b in boxes]
        cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape)  # noqa: E731
        return cls(np.repeat(np.asarray(frames, np.int64), counts), cat(boxes, (0, 7)).reshape(-1, 7),
                   cat(labels, 0).astype(np.int64), cat(velocities, (0, 2)).reshape(-1, 2),
                   None if scores is None else cat(scores, 0).astype(np.float64))


def devkit_yaw(yaw: np.ndarray) -> np.ndarray:
    """Yaw (N,) rad -> (N,) rad as the devkit reads it back from the box's quaternion:
    ``quaternion_yaw(Quaternion((cos(yaw/2), 0, 0, sin(yaw/2))))``, the rotation matrix from the
    same 4x4 products pyquaternion takes (so the same rounding), then arctan2 of its first column."""
    yaw = np.asarray(yaw, dtype=np.float64)
    w, z = np.cos(yaw / 2), np.sin(yaw / 2)
    zero = np.zeros_like(w)
    q = (w, zero, zero, z)
    q_matrix = np.stack([np.stack(r, axis=-1) for r in (
        (q[0], -q[1], -q[2], -q[3]), (q[1], q[0], -q[3], q[2]), (q[2], q[3], q[0], -q[1]), (q[3], -q[2], q[1], q[0]))], axis=-2)
    q_bar = np.stack([np.stack(r, axis=-1) for r in (
        (q[0], -q[1], -q[2], -q[3]), (q[1], q[0], q[3], -q[2]), (q[2], -q[3], q[0], q[1]), (q[3], q[2], -q[1], q[0]))], axis=-2)
    product = np.matmul(q_matrix, q_bar.transpose(0, 2, 1))         # (N,4,4)
    return np.arctan2(product[:, 2, 1], product[:, 1, 1])


def _angle_diff(x: np.ndarray, y: np.ndarray, period: float) -> np.ndarray:
    """The devkit's ``angle_diff``: the angle from y to x, in (-pi, pi] (rad)."""
    diff = (x - y + period / 2) % period - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def _greedy(dist: np.ndarray, sizes: np.ndarray, dist_ths: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching of several frames side by side.

    dist (n,mg) m: centre distance of each prediction to its frame's GT (``inf`` past the frame's
    count), rows grouped by frame, in matching order within each; sizes (F,) predictions per frame.
    Returns col (T,n) the matched GT column or -1, and d (T,n) its distance, per threshold."""
    n_th = len(dist_ths)
    ths = np.asarray(dist_ths, dtype=np.float64)[:, None]
    starts = np.cumsum(sizes) - sizes
    taken = np.zeros((n_th, len(sizes), dist.shape[1]), bool)
    col = np.full((n_th, len(dist)), -1, np.int64)
    d = np.full((n_th, len(dist)), np.inf)
    for r in range(int(sizes.max(initial=0))):
        frames = np.flatnonzero(sizes > r)
        rows = starts[frames] + r
        masked = np.where(taken[:, frames], np.inf, dist[rows][None])            # (T,f,mg)
        j = masked.argmin(axis=2)                                                  # first of the smallest
        dj = np.take_along_axis(masked, j[..., None], axis=2)[..., 0]
        ok = dj < ths
        t_idx, f_idx = np.nonzero(ok)
        taken[t_idx, frames[f_idx], j[t_idx, f_idx]] = True
        col[:, rows] = np.where(ok, j, -1)
        d[:, rows] = dj
    return col, d


def _match(gt: BoxArrays, pred: BoxArrays, g_rows: np.ndarray, p_rows: np.ndarray, dist_ths: Sequence[float]):
    """Match the predictions p_rows (in matching order, grouped by frame) to the GT g_rows (one class,
    frame order): -> (T,len(p_rows)) matched GT row of ``gt`` or -1, and its distance (m)."""
    n_th = len(dist_ths)
    gt_row = np.full((n_th, len(p_rows)), -1, np.int64)
    gt_d = np.full((n_th, len(p_rows)), np.inf)
    g_frames, g_start, g_count = np.unique(gt.frame[g_rows], return_index=True, return_counts=True)
    p_frame = pred.frame[p_rows]
    grp = np.searchsorted(g_frames, p_frame)
    has_gt = (grp < len(g_frames)) & (g_frames[np.minimum(grp, len(g_frames) - 1)] == p_frame)
    sel = np.flatnonzero(has_gt)
    if len(sel) == 0:
        return gt_row, gt_d
    grp = grp[sel]
    cut = np.flatnonzero(np.concatenate([[True], grp[1:] != grp[:-1]]))             # first row of each frame
    bounds = [0]
    for c in cut[1:]:
        if c - bounds[-1] > MATCH_CHUNK:
            bounds.append(int(c))
    bounds.append(len(sel))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        rows = sel[lo:hi]
        frames, sizes = np.unique(grp[lo:hi], return_counts=True)
        width = int(g_count[frames].max())
        slot = g_start[frames][:, None] + np.arange(width)[None]                         # (f,mg) into g_rows
        valid = np.arange(width)[None] < g_count[frames][:, None]
        g_pad = g_rows[np.where(valid, slot, 0)]
        frame_of_row = np.repeat(np.arange(len(frames)), sizes)
        p_xy = pred.boxes[p_rows[rows], :2]
        g_xy = gt.boxes[g_pad[frame_of_row], :2]                                         # (n,mg,2)
        dx = p_xy[:, None, 0] - g_xy[:, :, 0]
        dy = p_xy[:, None, 1] - g_xy[:, :, 1]
        dist = np.sqrt(dx * dx + dy * dy)                                                # the devkit's center_distance
        dist[~valid[frame_of_row] | np.isnan(dist)] = np.inf                             # NaN never wins a strict <
        col, d = _greedy(dist, sizes, dist_ths)
        matched = col >= 0
        frame_t = np.broadcast_to(frame_of_row, col.shape)
        gt_row[:, rows] = np.where(matched, g_pad[frame_t, np.maximum(col, 0)], -1)
        gt_d[:, rows] = d
    return gt_row, gt_d


def accumulate(gt: BoxArrays, pred: BoxArrays, class_index: int, dist_ths: Sequence[float]) -> list:
    """The devkit's ``accumulate(gt, pred, class_name, center_distance, th)`` for every th of
    ``dist_ths`` (m): -> one ``DetectionMetricData`` per threshold, in their order."""
    from nuscenes.eval.common.utils import cummean  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.eval.detection.data_classes import (
        DetectionMetricData,
    )  # optional: nuscenes-devkit, the [nuscenes] extra  # optional: nuscenes-devkit, the [nuscenes] extra

    class_name = DETECTION_CLASSES[class_index]
    g_rows = np.flatnonzero(gt.labels == class_index)
    npos = len(g_rows)
    if npos == 0:
        return [DetectionMetricData.no_predictions() for _ in dist_ths]
    p_all = np.flatnonzero(pred.labels == class_index)
    conf_all = pred.scores[p_all]
    sortind = np.lexsort((np.arange(len(p_all)), conf_all))[::-1]   # descending score, later box first on ties
    by_frame = sortind[np.argsort(pred.frame[p_all[sortind]], kind="stable")]
    gt_row, gt_d = _match(gt, pred, g_rows, p_all[by_frame], dist_ths)
    # back to the devkit's order
    pos = np.empty(len(by_frame), np.int64)
    pos[by_frame] = np.arange(len(by_frame))
    gt_row, gt_d = gt_row[:, pos[sortind]], gt_d[:, pos[sortind]]
    p_sorted = p_all[sortind]
    conf = conf_all[sortind]

    period = np.pi if class_name == "barrier" else 2 * np.pi
    yaw_pred = devkit_yaw(pred.boxes[p_sorted, 6])
    out = []
    for t in range(len(dist_ths)):
        is_tp = gt_row[t] >= 0
        if not is_tp.any():
            out.append(DetectionMetricData.no_predictions())
            continue
        g, p = gt_row[t][is_tp], p_sorted[is_tp]
        sa, sr = gt.boxes[g, 3:6], pred.boxes[p, 3:6]
        intersection = np.minimum(sa, sr)
        intersection = intersection[:, 0] * intersection[:, 1] * intersection[:, 2]
        union = sa[:, 0] * sa[:, 1] * sa[:, 2] + sr[:, 0] * sr[:, 1] * sr[:, 2] - intersection
        dv = pred.velocities[p] - gt.velocities[g]
        match_data = {
            "trans_err": gt_d[t][is_tp],
            "vel_err": np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]),
            "scale_err": 1 - intersection / union,
            "orient_err": np.abs(_angle_diff(devkit_yaw(gt.boxes[g, 6]), yaw_pred[is_tp], period)),
            "attr_err": np.full(len(g), np.nan),
        }
        match_conf = conf[is_tp]

        # the devkit's accumulate from here on
        tp = np.cumsum(is_tp.astype(np.int64)).astype(float)
        fp = np.cumsum((~is_tp).astype(np.int64)).astype(float)
        prec = tp / (fp + tp)
        rec = tp / float(npos)
        rec_interp = np.linspace(0, 1, DetectionMetricData.nelem)
        prec = np.interp(rec_interp, rec, prec, right=0)
        conf_interp = np.interp(rec_interp, rec, conf, right=0)
        for key in match_data:
            tmp = cummean(np.array(match_data[key]))
            match_data[key] = np.interp(conf_interp[::-1], match_conf[::-1], tmp[::-1])[::-1]
        out.append(DetectionMetricData(recall=rec_interp, precision=prec, confidence=conf_interp, **match_data))
    return out
