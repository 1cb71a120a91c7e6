"""Detection mAP / NDS through the devkit, against hand-computed values."""

import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval.detection import (
    DetectionMetricConfig,
    detection_metrics,
    detection_metrics_from_predictions,
)


def _frame(token, boxes, labels, velocities=None):
    return eval_sample(token, boxes=boxes, labels=labels, velocities=velocities)


def test_perfect_predictions_give_map_one_and_nds_one():
    samples = [
        _frame("a", [[0, 10, 0, 2, 4.5, 1.6, 1.0], [3, -5, 0, 0.7, 0.7, 1.8, 0.0]], [0, 8], [[1, 2], [0.5, 0]]),
        _frame("b", [[-4, 20, 0, 2.5, 10, 3, 2.0]], [1], [[0, 5]]),
    ]
    boxes = [s.boxes for s in samples]
    scores = [np.ones(len(s.boxes)) for s in samples]
    labels = [s.labels for s in samples]
    vels = [s.velocities for s in samples]
    m = detection_metrics(boxes, scores, labels, vels, samples)
    assert m["classes"] == ["car", "truck", "pedestrian"]
    assert m["mAP"] == pytest.approx(1.0)
    for name in ("ATE", "ASE", "AOE", "AVE"):
        assert m["tp_errors"][name] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(m["tp_errors"]["AAE"])
    assert m["NDS"] == pytest.approx(1.0)
    assert m["NDS_aae_zero"] == pytest.approx(0.9)   # the devkit's formula: AAE scores 0 of 10


def test_one_false_positive_and_one_shifted_true_positive_by_hand():
    # Two GT cars; the highest-scoring prediction (0.9) is far from both (FP at every threshold),
    # the second (0.8) is 0.7 m from GT A (a TP at 1/2/4 m, an FP at 0.5 m), with velocity error 0.5.
    gt = _frame("f", [[0, 10, 0, 2, 4.5, 1.6, 0.3], [5, 10, 0, 2, 4.5, 1.6, 0.3]], [0, 0], [[0, 0], [0, 0]])
    boxes = [np.array([[-10, -20, 0, 2, 4.5, 1.6, 0.3], [0.7, 10, 0, 2, 4.5, 1.6, 0.3]])]
    m = detection_metrics(boxes, [np.array([0.9, 0.8])], [np.array([0, 0])], [np.array([[0, 0], [0.3, 0.4]])], [gt])
    # At 1/2/4 m: precision (0, 1/2) at recall (0, 1/2), interpolated linearly: p(r) = r up to r = 0.5,
    # 0 beyond. AP = mean over r = 0.11 ... 1.00 of max(0, p - 0.1) / 0.9 = (1 + ... + 40) / 100 / 90 / 0.9.
    ap_matched = (40 * 41 / 2) / 100 / 90 / 0.9
    car = m["per_class"]["car"]
    assert car["AP@0.5"] == pytest.approx(0.0)
    for th in (1.0, 2.0, 4.0):
        assert car[f"AP@{th}"] == pytest.approx(ap_matched)
    assert m["mAP"] == pytest.approx(3 * ap_matched / 4)
    assert car["ATE"] == pytest.approx(0.7)
    assert car["ASE"] == pytest.approx(0.0, abs=1e-9)
    assert car["AOE"] == pytest.approx(0.0, abs=1e-9)
    assert car["AVE"] == pytest.approx(0.5)
    expected_nds = (5 * 3 * ap_matched / 4 + (1 - 0.7) + 1 + 1 + (1 - 0.5)) / 9
    assert m["NDS"] == pytest.approx(expected_nds)

    # The devkit's literal ten-class mean: absent classes have AP 0 and TP errors 1; the cone has no
    # AOE/AVE and the barrier no AVE (NaN, left out of the class mean).
    allm = detection_metrics(boxes, [np.array([0.9, 0.8])], [np.array([0, 0])], [np.array([[0, 0], [0.3, 0.4]])], [gt],
                             DetectionMetricConfig(mean_over="all"))
    assert allm["mAP"] == pytest.approx(3 * ap_matched / 4 / 10)
    assert allm["tp_errors"]["ATE"] == pytest.approx((0.7 + 9) / 10)
    assert allm["tp_errors"]["AOE"] == pytest.approx((0 + 8) / 9)
    assert allm["tp_errors"]["AVE"] == pytest.approx((0.5 + 7) / 8)
    scores = (1 - 0.97) + (1 - 0.9) + (1 - 8 / 9) + (1 - 7.5 / 8)
    assert allm["NDS_aae_zero"] == pytest.approx((5 * allm["mAP"] + scores) / 10)


def test_boxes_outside_the_perception_range_are_dropped():
    gt = _frame("r", [[0, 10, 0, 2, 4.5, 1.6, 0], [20, 10, 0, 2, 4.5, 1.6, 0]], [0, 0])
    # Only the in-range GT is predicted: recall 1 on what is kept.
    m = detection_metrics([gt.boxes[:1]], [np.ones(1)], [np.zeros(1, int)], [np.zeros((1, 2))], [gt])
    assert m["per_class"]["car"]["num_gt"] == 1 and m["mAP"] == pytest.approx(1.0)


def test_clear_errors():
    gt = _frame("e", [[0, 10, 0, 2, 4.5, 1.6, 0]], [0])
    with pytest.raises(ValueError, match="frames"):
        detection_metrics([], [], [], [], [gt])
    with pytest.raises(ValueError, match="sizes"):
        detection_metrics([np.array([[0, 10, 0, 0, 4.5, 1.6, 0]])], [np.ones(1)], [np.zeros(1, int)], [np.zeros((1, 2))], [gt])


def test_from_predictions_keeps_the_top_scoring_queries():
    gt = _frame("p", [[0, 10, 0, 2, 4.5, 1.6, 0]], [0])
    boxes = np.array([[[0, 10, 0, 2, 4.5, 1.6, 0], [5, 5, 0, 2, 4.5, 1.6, 0], [-5, 5, 0, 2, 4.5, 1.6, 0]]])
    preds = {"det_boxes": boxes, "det_scores": np.array([[0.5, 0.9, 0.1]]), "det_labels": np.zeros((1, 3), int),
             "det_velocities": np.zeros((1, 3, 2))}
    # keeping 1 keeps only the false positive (0.9): AP 0; keeping all: precision 1/2 at recall 1
    assert detection_metrics_from_predictions(preds, [gt], max_per_frame=1)["mAP"] == 0.0
    direct = detection_metrics(boxes, preds["det_scores"], preds["det_labels"], preds["det_velocities"], [gt])
    assert detection_metrics_from_predictions(preds, [gt], max_per_frame=100)["mAP"] == pytest.approx(direct["mAP"])
    # by hand: the devkit interpolates precision linearly from (recall 0, 0) to (1, 1/2), and reads 1/3 at
    # recall 1; AP = mean over recall 0.11..1.00 of max(0, p - 0.1) / 0.9 = (15.8 + 7/30) / 81 = 481/2430
    assert direct["mAP"] == pytest.approx(481 / 2430, rel=1e-9)
