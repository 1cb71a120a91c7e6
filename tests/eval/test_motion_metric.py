"""Motion minADE / minFDE / MR / EPA against a hand case."""

import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval.motion import (
    MotionMetricConfig,
    match_agents,
    motion_metrics,
    motion_metrics_from_predictions,
)

K = np.arange(1, 7)


def path(x0, y0, dx, dy):
    return np.stack([x0 + dx * K, y0 + dy * K], axis=1)


def test_motion_metrics_hand_case():
    a = path(0, 10, 0, 1.0)      # car, full future
    b = path(5, 0, 0, 0.5)       # pedestrian, full future
    c = path(-8, 5, 1.0, 0)      # car, only 3 valid steps
    d = np.repeat([[3.0, 3.0]], 6, axis=0)  # cone: ignored
    mask = np.ones((4, 6), bool)
    mask[2, 3:] = False
    gt = eval_sample("mo", boxes=[[0, 10, 0, 2, 4.5, 1.6, 0], [5, 0, 0, .7, .7, 1.8, 0], [-8, 5, 0, 2, 4.5, 1.6, 0],
                                  [3, 3, 0, .5, .5, 1, 0]],
                     labels=[0, 8, 0, 9], agent_future=np.stack([a, b, c, d]), agent_future_mask=mask)
    last_off = np.zeros((6, 2))
    last_off[-1, 1] = 3.0
    p0 = np.stack([a + [1.0, 0.0], a + last_off])          # ADE min(1, 0.5) = 0.5, FDE min(1, 3) = 1
    p1 = np.stack([c + [0.0, 2.0], c + [0.0, 2.0]])        # ADE 2 over the 3 valid steps
    p2 = np.stack([b + [2.5, 0.0], b + [2.5, 0.0]])        # ADE 2.5, FDE 2.5 -> a miss
    p3 = np.stack([a, a])                                   # far away: a false positive
    p4 = np.stack([a, a])                                   # closest to A but below the score threshold
    boxes = np.array([[0.5, 10], [-8.5, 5.2], [5, 1.0], [20, 20], [0, 10.2]])
    m = motion_metrics([boxes], [np.array([0.9, 0.8, 0.7, 0.95, 0.5])], [np.array([0, 1, 8, 0, 0])],
                       [np.stack([p0, p1, p2, p3, p4])], [gt])
    car, ped = m["per_class"]["car"], m["per_class"]["pedestrian"]
    assert car["minADE"] == pytest.approx((0.5 + 2.0) / 2)
    assert car["minFDE"] == pytest.approx(1.0)
    assert car["MR"] == pytest.approx(0.0)
    assert car["EPA"] == pytest.approx((1 - 0.5 * 1) / 1)
    assert (car["num_matched"], car["num_gt_full_future"], car["num_fp"]) == (2, 1, 1)
    assert ped["minADE"] == pytest.approx(2.5) and ped["minFDE"] == pytest.approx(2.5)
    assert ped["MR"] == pytest.approx(1.0) and ped["EPA"] == pytest.approx(0.0)
    assert m["minADE"] == car["minADE"] and m["MR"] == car["MR"]


def test_hungarian_beats_greedy_on_a_crossed_pair():
    pred = np.array([[0.0, 1.5], [0.0, 0.0]])
    gt = np.array([[0.0, 0.0], [0.0, 3.0]])
    labels = np.array([0, 0])
    scores = np.array([0.9, 0.8])
    hung = match_agents(pred, labels, scores, gt, labels, MotionMetricConfig())
    assert hung.tolist() == [1, 0]
    greedy = match_agents(pred, labels, scores, gt, labels, MotionMetricConfig(matching="greedy"))
    assert greedy.tolist() == [0, -1]


def test_static_classes_never_match_and_empty_groups_are_nan():
    gt = eval_sample("st", boxes=[[0, 10, 0, .5, .5, 1, 0]], labels=[9])
    m = motion_metrics([np.array([[0, 10]])], [np.array([0.9])], [np.array([9])], [np.zeros((1, 6, 6, 2))], [gt])
    assert np.isnan(m["minADE"]) and m["per_class"]["car"]["num_fp"] == 0


def test_from_predictions_matches_the_direct_call():
    a = path(0, 10, 0, 1.0)
    gt = eval_sample("fp", boxes=[[0, 10, 0, 2, 4.5, 1.6, 0]], labels=[0], agent_future=a[None])
    trajs = np.stack([np.stack([a + [0.4, 0], a + [1.0, 0]]), np.stack([a, a])])[None]  # (1,2,2,6,2)
    preds = {"det_boxes": np.array([[[0.2, 10, 0, 2, 4.5, 1.6, 0], [0, 40, 0, 2, 4.5, 1.6, 0]]]),
             "det_scores": np.array([[0.9, 0.8]]), "det_labels": np.zeros((1, 2), int), "motion_trajs": trajs}
    m = motion_metrics_from_predictions(preds, [gt])
    assert m["minADE"] == pytest.approx(0.4) and m["per_class"]["car"]["num_fp"] == 1
    assert motion_metrics_from_predictions(preds, [gt], max_per_frame=1)["per_class"]["car"]["num_fp"] == 0
