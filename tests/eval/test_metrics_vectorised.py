"""The vectorised perception metrics give the numbers the per-frame loops gave.

The reference is ``metrics_reference``: verbatim copies of map_ap.py, detection.py (through the
devkit's DetectionBox / accumulate) and resample_polyline from before the change. Random frames
with the awkward cases: no GT, no predictions, one class only, repeated points (zero-length
segments), closed and degenerate polylines, copies of GT lines and boxes (distance ~0), several
predictions on one GT, ties in scores, boxes exactly at a threshold, out-of-range boxes, NaN
velocities; and the chunked code paths with tiny chunks.
"""

import math

import metrics_reference as ref
import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval import detection, detection_accumulate, map_ap
from causalvad.geometry import resample_polyline, resample_polylines


def same(a, b, tol=0.0, path="result"):
    """Nested dicts / lists / numbers equal (NaN equals NaN), floats within ``tol``."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            same(a[k], b[k], tol, f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, tol, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol, (path, a, b)
    else:
        assert a == b, (path, a, b)


# ---------------------------------------------------------------- polylines
def awkward_lines(rng, n=40, p=20):
    """(n*7, p, 2): plain random walks, repeated points, closed, degenerate, sub-1e-9 steps, a point
    repeated after a near-repeat (a zero step once compacted), straight lines."""
    walk = rng.normal(0, 3, (n, p, 2)).cumsum(axis=1) + rng.uniform(-20, 20, (n, 1, 2))
    repeated, closed, degenerate, tiny = walk.copy(), walk.copy(), np.repeat(walk[:, :1], p, axis=1), walk.copy()
    if p >= 2:
        repeated[::2, -1] = repeated[::2, -2]
        repeated[::3, 0] = repeated[::3, 1]
        closed[:, -1] = closed[:, 0]
        degenerate[::2, -1] += 3e-10
    if p >= 7:
        repeated[:, 3:6] = repeated[:, 2:3]
        tiny[:, 1] = tiny[:, 0] + 0.9e-9
        tiny[:, 2] = tiny[:, 0] + np.array([1.6e-9, 0.0])
        tiny[:, 3] = tiny[:, 0]
    straight = np.linspace(0, 1, p)[None, :, None] * rng.uniform(-10, 10, (n, 1, 2)) + rng.uniform(-5, 5, (n, 1, 2))
    model_like = rng.uniform(-15, 15, (n, p, 2)).astype(np.float32).astype(np.float64)
    return np.concatenate([walk, repeated, closed, degenerate, tiny, straight, model_like])


@pytest.mark.parametrize("num", [100, 20, 7, 2, 1])
def test_resample_polylines_equals_resample_polyline(num):
    rng = np.random.default_rng(num)
    for lines in (awkward_lines(rng), awkward_lines(rng, n=5, p=2), awkward_lines(rng, n=3, p=1),
                  rng.normal(0, 5, (6, 30, 2)).astype(np.float32)):
        want = np.stack([resample_polyline(p, num) for p in lines])
        np.testing.assert_allclose(resample_polylines(lines, num), want, rtol=0, atol=1e-12)   # bitwise here
    with_nan = awkward_lines(rng, n=6)
    with_nan[:10, 5] = np.nan
    with_nan[10:20, 0] = np.nan
    with np.errstate(invalid="ignore"):
        want = np.stack([resample_polyline(p, num) for p in with_nan])
        np.testing.assert_allclose(resample_polylines(with_nan, num), want, rtol=0, atol=1e-12)
    assert resample_polylines(np.zeros((0, 20, 2)), num).shape == (0, num, 2)


def test_chamfer_matrix_equals_the_reference():
    rng = np.random.default_rng(1)
    pred = resample_polylines(awkward_lines(rng, n=4), 100)
    gt = resample_polylines(awkward_lines(rng, n=3), 100)
    gt[:5] = pred[:5]                      # identical lines: distances at the rounding floor
    # the same BLAS arithmetic, so equal here to the bit; the tolerance only allows another BLAS
    # kernel its rounding (3e-8 m is the floor of |g|^2 + |p|^2 - 2 g.p on identical lines)
    for cutoff in (np.inf, 1.5, 0.0):
        np.testing.assert_allclose(map_ap.chamfer_matrix(pred, gt, cutoff), ref.chamfer_matrix(pred, gt, cutoff), rtol=1e-12, atol=1e-7)
    odd_p, odd_g = rng.normal(0, 2, (5, 30, 2)), rng.normal(0, 2, (4, 40, 2))   # P != G
    np.testing.assert_allclose(map_ap.chamfer_matrix(odd_p, odd_g), ref.chamfer_matrix(odd_p, odd_g), rtol=1e-12, atol=1e-7)
    assert map_ap.chamfer_matrix(pred[:0], gt).shape == (0, len(gt))
    assert map_ap.chamfer_matrix(pred, gt[:0]).shape == (len(pred), 0)


def test_average_precision_area_equals_the_reference():
    rng = np.random.default_rng(2)
    for n in (0, 1, 5, 200):
        tp = np.cumsum(rng.random(n) < 0.5).astype(float)
        rec, prec = tp / max(tp[-1] if n else 1, 1), tp / np.arange(1, n + 1)
        assert map_ap.average_precision_area(rec, prec) == ref.average_precision_area(rec, prec)


# ---------------------------------------------------------------- map AP
def map_case(rng, n_frames=40, points=20):
    """Samples and per-frame predictions (lines, scores, labels) with every awkward case."""
    pool = awkward_lines(rng, n=12, p=20)
    samples, lines, scores, labels = [], [], [], []
    for f in range(n_frames):
        kind = f % 6              # 0 no GT, 1 no predictions, 2 one class, 3-5 mixed
        k = 0 if kind == 0 else int(rng.integers(1, 9))
        gt = pool[rng.integers(0, len(pool), k)]
        gl = np.full(k, int(rng.integers(0, 3))) if kind == 2 else rng.integers(0, 3, k)
        samples.append(eval_sample(f"m{f}", map_polylines=gt, map_labels=gl))
        if kind == 1:
            lines.append(np.zeros((0, points, 2)))
            scores.append(np.zeros(0))
            labels.append(np.zeros(0, np.int64))
            continue
        src = rng.integers(0, k, 12) if k else np.zeros(12, int)
        base = gt[src] if k else pool[rng.integers(0, len(pool), 12)]
        noise = rng.choice([0.0, 0.1, 0.4, 0.8, 1.5], size=(12, 1, 1)) * rng.normal(0, 1, (12, 20, 2))
        pl = base + noise
        pl[-3:] = pool[rng.integers(0, len(pool), 3)]          # junk
        if points != 20:
            pl = np.stack([resample_polyline(p, points) for p in pl])
        lab = gl[src].copy() if k else rng.integers(0, 3, 12)
        lab[rng.random(12) < 0.15] = rng.integers(0, 3)        # some with the wrong class
        lab[rng.random(12) < 0.05] = 3                         # a class no metric knows: ignored
        lines.append(pl)
        scores.append(rng.integers(0, 6, 12) / 5.0)            # few values: ties
        labels.append(lab)
    return samples, lines, scores, labels


@pytest.mark.parametrize("points", [20, 31])
def test_map_ap_equals_the_reference(points):
    rng = np.random.default_rng(points)
    samples, lines, scores, labels = map_case(rng, points=points)
    want = ref.map_ap(lines, scores, labels, samples)
    assert want["mAP"] > 0.05 and want["AP"]["divider"]["1.5"] < 1.0     # a case that discriminates
    same(map_ap.map_ap(lines, scores, labels, samples), want, tol=1e-12)
    cfg = map_ap.MapAPConfig(thresholds=(0.3, 1.0, 2.5), num_sample=20)
    same(map_ap.map_ap(lines, scores, labels, samples, cfg),
         ref.map_ap(lines, scores, labels, samples, ref.MapAPConfig(thresholds=(0.3, 1.0, 2.5), num_sample=20)), tol=1e-12)


def test_map_ap_chunked_equals_the_reference(monkeypatch):
    rng = np.random.default_rng(7)
    samples, lines, scores, labels = map_case(rng, n_frames=18)
    want = ref.map_ap(lines, scores, labels, samples)
    monkeypatch.setattr(map_ap, "LINE_CHUNK", 9)
    monkeypatch.setattr(map_ap, "PAIR_CHUNK", 3)
    monkeypatch.setattr(map_ap, "RESAMPLE_CHUNK", 4)
    same(map_ap.map_ap(lines, scores, labels, samples), want, tol=1e-12)


def test_map_ap_edge_cases_equal_the_reference():
    rng = np.random.default_rng(3)
    samples, lines, scores, labels = map_case(rng, n_frames=6)
    empty = [eval_sample("e0"), eval_sample("e1")]
    no_pred = [np.zeros((0, 20, 2))] * 2, [np.zeros(0)] * 2, [np.zeros(0, int)] * 2
    for args in ((lines[:1], scores[:1], labels[:1], samples[:1]),   # a frame without GT
                 (*no_pred, empty), ([], [], [], []), (*no_pred, samples[2:4])):
        same(map_ap.map_ap(*args), ref.map_ap(*args), tol=1e-12)
    preds = {"map_polylines": np.stack([np.resize(x, (12, 20, 2)) for x in lines]),
             "map_scores": np.stack([np.resize(x, 12) for x in scores]),
             "map_labels": np.stack([np.resize(x, 12) for x in labels])}
    for k in (5, 50, 0):
        same(map_ap.map_ap_from_predictions(preds, samples, max_per_frame=k),
             ref.map_ap_from_predictions(preds, samples, max_per_frame=k), tol=1e-12)
    with pytest.raises(ValueError, match="must be"):
        map_ap.map_ap([np.zeros((2, 20))], [np.zeros(2)], [np.zeros(2, int)], samples[:1])
    with pytest.raises(ValueError, match="polylines"):
        map_ap.map_ap([np.zeros((2, 20, 2))], [np.zeros(1)], [np.zeros(2, int)], samples[:1])


# ---------------------------------------------------------------- detection
def det_case(rng, n_frames=40):
    """Samples and per-frame predictions (boxes, scores, labels, velocities), awkward cases included."""
    samples, boxes, scores, labels, vels = [], [], [], [], []
    for f in range(n_frames):
        kind = f % 6              # 0 no GT, 1 no predictions, 2 one class, 3-5 mixed
        k = 0 if kind == 0 else int(rng.integers(1, 13))
        xy = np.stack([rng.uniform(-18, 18, k), rng.uniform(-34, 34, k)], axis=1)
        xy[: k // 3] = np.round(xy[: k // 3])                   # integer centres: exact distances
        size = rng.uniform(0.4, 6.0, (k, 3))
        yaw = rng.choice([0.0, np.pi, -np.pi / 2, 1.0], k) * (rng.random(k) < 0.3) + rng.uniform(-np.pi, np.pi, k) * (rng.random(k) >= 0.3)
        gt_boxes = np.concatenate([xy, rng.normal(0, 0.5, (k, 1)), size, yaw[:, None]], axis=1)
        gl = np.full(k, int(rng.integers(0, 10))) if kind == 2 else rng.integers(0, 10, k)
        gv = rng.normal(0, 3, (k, 2))
        gv[rng.random(k) < 0.1] = np.nan
        samples.append(eval_sample(f"d{f}", boxes=gt_boxes, labels=gl, velocities=gv))
        if kind == 1:
            boxes.append(np.zeros((0, 7)))
            scores.append(np.zeros(0))
            labels.append(np.zeros(0, np.int64))
            vels.append(np.zeros((0, 2)))
            continue
        n = 14
        src = rng.integers(0, max(k, 1), n)
        junk = np.concatenate([rng.uniform(-15, 15, (n, 2)), np.zeros((n, 1)), np.ones((n, 3)), np.zeros((n, 1))], axis=1)
        pb = gt_boxes[src].copy() if k else junk
        pb[:, :2] += rng.choice([0.0, 0.3, 0.9, 2.5], (n, 1)) * rng.normal(0, 1, (n, 2))
        pb[: n // 4, 0] = np.round(pb[: n // 4, 0]) + 0.5 * rng.integers(-2, 3, n // 4)   # 0.5 m steps on integer centres
        pb[:, 3:6] *= rng.uniform(0.7, 1.3, (n, 3))
        pb[:, 6] += rng.normal(0, 0.4, n)
        pb[-2:, :2] = rng.uniform(-15, 15, (2, 2))                   # junk
        pl = gl[src].copy() if k else rng.integers(0, 10, n)
        pl[rng.random(n) < 0.1] = rng.integers(0, 10)
        pv = (gv[src] if k else np.zeros((n, 2))) + rng.normal(0, 1, (n, 2))
        pv[rng.random(n) < 0.05] = np.nan
        boxes.append(pb)
        scores.append(rng.integers(0, 8, n) / 7.0)                  # ties, and zeros
        labels.append(pl)
        vels.append(pv)
    return boxes, scores, labels, vels, samples


CONFIGS = [{}, {"mean_over": "all"}, {"range_filter": "devkit"}, {"score_threshold": 0.3, "max_boxes_per_sample": 4}]


@pytest.mark.parametrize("overrides", CONFIGS)
def test_detection_metrics_equal_the_devkit_route(overrides):
    rng = np.random.default_rng(len(str(overrides)))
    case = det_case(rng)
    want = ref.detection_metrics(*case, config=ref.DetectionMetricConfig(**overrides))
    assert 0.01 < want["mAP"] < 0.95                                     # a case that discriminates
    same(detection.detection_metrics(*case, config=detection.DetectionMetricConfig(**overrides)), want, tol=1e-12)


def test_detection_chunked_and_edge_cases(monkeypatch):
    rng = np.random.default_rng(11)
    boxes, scores, labels, vels, samples = case = det_case(rng, n_frames=24)
    monkeypatch.setattr(detection_accumulate, "MATCH_CHUNK", 5)
    same(detection.detection_metrics(*case), ref.detection_metrics(*case), tol=1e-12)
    for sub in (slice(0, 1), slice(1, 2), slice(0, 0)):               # only no-GT / no-prediction frames / nothing
        args = (boxes[sub], scores[sub], labels[sub], vels[sub], samples[sub])
        same(detection.detection_metrics(*args), ref.detection_metrics(*args), tol=1e-12)
    q = 14
    preds = {"det_boxes": np.stack([np.resize(b, (q, 7)) if len(b) else np.tile([0, 5, 0, 1, 1, 1, 0.0], (q, 1)) for b in boxes]),
             "det_scores": np.stack([np.resize(s, q) if len(s) else np.zeros(q) for s in scores]),
             "det_labels": np.stack([np.resize(lab, q) if len(lab) else np.zeros(q, int) for lab in labels]),
             "det_velocities": np.stack([np.resize(v, (q, 2)) if len(v) else np.zeros((q, 2)) for v in vels])}
    for k in (3, 100):
        same(detection.detection_metrics_from_predictions(preds, samples, max_per_frame=k),
             ref.detection_metrics_from_predictions(preds, samples, max_per_frame=k), tol=1e-12)


def test_accumulate_equals_the_devkit_accumulate():
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.detection.algo import accumulate

    rng = np.random.default_rng(5)
    boxes, scores, labels, vels, samples = det_case(rng, n_frames=30)
    gt_eval, pred_eval = EvalBoxes(), EvalBoxes()
    order = [np.argsort(-s, kind="stable") for s in scores]
    for f, s in enumerate(samples):
        gt_eval.add_boxes(s.token, ref._to_boxes(s.token, s.boxes, s.labels, s.velocities))
        o = order[f]
        pred_eval.add_boxes(s.token, ref._to_boxes(s.token, boxes[f][o], labels[f][o], vels[f][o], scores[f][o]))
    frames = range(len(samples))
    gt = detection_accumulate.BoxArrays.concat(frames, [s.boxes for s in samples], [s.labels for s in samples],
                                               [s.velocities for s in samples])
    pred = detection_accumulate.BoxArrays.concat(frames, [b[o] for b, o in zip(boxes, order)], [x[o] for x, o in zip(labels, order)],
                                                 [v[o] for v, o in zip(vels, order)], [x[o] for x, o in zip(scores, order)])
    ths = (0.5, 1.0, 2.0, 4.0)
    fields = ("recall", "precision", "confidence", "trans_err", "vel_err", "scale_err", "orient_err", "attr_err")
    for c, name in enumerate(detection.DETECTION_CLASSES):
        for th, got in zip(ths, detection_accumulate.accumulate(gt, pred, c, ths)):
            want = accumulate(gt_eval, pred_eval, name, center_distance, th)
            for field in fields:
                np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=0, atol=1e-12, err_msg=f"{name} {th} {field}")


def test_devkit_yaw_is_the_quaternion_round_trip():
    from nuscenes.eval.common.utils import quaternion_yaw
    from pyquaternion import Quaternion

    rng = np.random.default_rng(6)
    yaw = np.concatenate([[0.0, -0.0, np.pi, -np.pi, np.pi / 2, -np.pi / 2, 2 * np.pi, 7.5, -20.0], rng.uniform(-4, 4, 300)])
    want = np.array([quaternion_yaw(Quaternion(ref._quaternion_z(float(y)))) for y in yaw])
    np.testing.assert_allclose(detection_accumulate.devkit_yaw(yaw), want, rtol=0, atol=1e-15)
