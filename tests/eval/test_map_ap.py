"""Chamfer map AP against a hand-computed case."""

import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval.map_ap import (
    average_precision_area,
    chamfer_matrix,
    map_ap,
    map_ap_from_predictions,
)
from causalvad.geometry import resample_polyline


def line(x, y0=0.0, y1=10.0):
    return np.stack([np.full(20, x), np.linspace(y0, y1, 20)], axis=1)


def square(cx, cy, half=2.0):
    t = np.linspace(0, 4, 20)
    pts = []
    for s in t:  # walk the closed boundary once, corner (cx-h, cy-h) first
        side, u = int(min(s, 3.999)), s - int(min(s, 3.999))
        a = [(-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1)]
        p0, p1 = np.array(a[side]), np.array(a[side + 1])
        pts.append([cx, cy] + half * (p0 + u * (p1 - p0)))
    return np.array(pts)


def test_chamfer_distance_by_hand():
    pred = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    gt = np.array([[[0.0, 1.0]]])
    # pred->gt: (1 + sqrt 5) / 2; gt->pred: 1; chamfer = mean of the two
    assert chamfer_matrix(pred, gt)[0, 0] == pytest.approx(((1 + np.sqrt(5)) / 2 + 1) / 2)
    # parallel lines 0.3 m apart, same sampling: 0.3
    a, b = resample_polyline(line(0.0), 100), resample_polyline(line(0.3), 100)
    assert chamfer_matrix(a[None], b[None])[0, 0] == pytest.approx(0.3)


def test_resample_is_even_along_length():
    pts = resample_polyline(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]]), 5)  # length 4
    assert pts == pytest.approx(np.array([[0, 0], [1, 0], [1, 1], [1, 2], [1, 3]]))


def test_voc_area_ap():
    # recall (1/3, 1/3, 1/3), precision (0.5, 1/3, 0.25): envelope 0.5 over [0, 1/3]
    assert average_precision_area(np.array([1 / 3, 1 / 3, 1 / 3]), np.array([0.5, 1 / 3, 0.25])) == pytest.approx(1 / 6)


def test_map_ap_hand_case():
    f1 = eval_sample("m1", map_polylines=[line(0.0), square(5.0, 20.0)], map_labels=[0, 1])
    f2 = eval_sample("m2", map_polylines=[line(0.0), line(12.0)], map_labels=[0, 0])
    preds = [
        np.stack([line(0.3), line(1.2), line(-14.0, -30, -20), square(5.0, 20.0), line(10.0)]),
        np.stack([line(0.7)]),
    ]
    scores = [np.array([0.9, 0.8, 0.7, 0.6, 0.5]), np.array([0.95])]
    labels = [np.array([0, 0, 0, 1, 2]), np.array([0])]
    m = map_ap(preds, scores, labels, [f1, f2])
    div = m["AP"]["divider"]
    # 0.5 m: order 0.95 (d 0.7, FP), 0.9 (d 0.3, TP), 0.8 (FP), 0.7 (FP); 3 GT -> AP 1/6
    assert div["0.5"] == pytest.approx(1 / 6)
    # 1.0 m: TP, TP, FP (its nearest GT is taken: no fall-back), FP -> AP 2/3; same at 1.5 m
    assert div["1.0"] == pytest.approx(2 / 3)
    assert div["1.5"] == pytest.approx(2 / 3)
    assert div["mean"] == pytest.approx(0.5)
    assert m["AP"]["ped_crossing"]["mean"] == pytest.approx(1.0)
    assert m["num_gt"] == {"divider": 3, "ped_crossing": 1, "boundary": 0}
    # boundary has no GT: left out of the mean
    assert m["mAP_at"]["0.5"] == pytest.approx((1 / 6 + 1) / 2)
    assert m["mAP"] == pytest.approx(0.75)


def test_frame_count_mismatch_is_an_error():
    with pytest.raises(ValueError, match="frames"):
        map_ap([], [], [], [eval_sample()])


def test_from_predictions_keeps_the_top_scoring_elements():
    f = eval_sample("p", map_polylines=[line(0.0)], map_labels=[0])
    preds = {"map_polylines": np.stack([line(0.1), line(-12.0)])[None], "map_scores": np.array([[0.4, 0.9]]),
             "map_labels": np.zeros((1, 2), int)}
    # top-1 keeps only the far line: AP 0; top-2: FP then TP -> precision 1/2 at recall 1 -> AP 0.5
    assert map_ap_from_predictions(preds, [f], max_per_frame=1)["mAP"] == 0.0
    assert map_ap_from_predictions(preds, [f], max_per_frame=2)["mAP"] == pytest.approx(0.5)


def test_bounding_box_gate_only_skips_pairs_beyond_the_cutoff():
    rng = np.random.default_rng(0)
    pred = np.cumsum(rng.normal(0, 1, (6, 30, 2)), axis=1) + rng.uniform(-8, 8, (6, 1, 2))
    gt = np.cumsum(rng.normal(0, 1, (5, 40, 2)), axis=1) + rng.uniform(-8, 8, (5, 1, 2))
    naive = np.array([[(np.linalg.norm(p[:, None] - g[None], axis=-1).min(1).mean()
                        + np.linalg.norm(p[:, None] - g[None], axis=-1).min(0).mean()) / 2 for g in gt] for p in pred])
    full = chamfer_matrix(pred, gt)
    assert full == pytest.approx(naive)
    gated = chamfer_matrix(pred, gt, cutoff=1.5)
    finite = np.isfinite(gated)
    assert gated[finite] == pytest.approx(naive[finite])
    assert np.all(naive[~finite] > 1.5) and (~finite).any()
