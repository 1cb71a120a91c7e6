"""Brake recall, false-brake rate, balanced event score and key frames on hand-built trajectories."""

import numpy as np
import pytest

from causalvad.audit.estimands import metric_data
from causalvad.eval.bootstrap import point
from causalvad.audit.events import EventConfig, accel_sign_change, brakes, event_arrays, event_metrics, step_speeds

V0 = 10.0  # m/s, the current speed of every frame


def _path(steps):
    """(6, 2) straight-ahead positions from the 0.5 s step lengths (m)."""
    return np.stack([np.zeros(6), np.cumsum(steps)], axis=1)


CRUISE = _path([5, 5, 5, 5, 5, 5])         # v = 10 every step: no brake, a = 0: not key
BRAKE = _path([5, 4, 3, 3, 3, 3])          # v = 10, 8, 6, 6, 6, 6: drop 4 > 1 -> brakes
WOBBLE = _path([5, 5.4, 5, 5, 5, 5])       # v = 10, 10.8, 10, ...: a = 0, +1.6, -1.6, 0, 0, 0 -> sign change
MILD = _path([5, 4.6, 4.6, 4.6, 4.6, 4.6])  # v drops 0.8 <= 1: no brake; a = 0, -1.6, 0, ...: no sign change


def test_speeds_brakes_and_sign_changes_by_hand():
    speed = np.full(4, V0)
    trajs = np.stack([CRUISE, BRAKE, WOBBLE, MILD])
    np.testing.assert_allclose(step_speeds(trajs, speed)[1], [10, 10, 8, 6, 6, 6, 6])
    assert brakes(trajs, speed).tolist() == [False, True, False, False]
    assert accel_sign_change(trajs, speed).tolist() == [False, False, True, False]
    # a threshold above the 4 m/s drop, and an accel_eps above 1.6 m/s^2, switch both off
    assert not brakes(trajs, speed, EventConfig(decel_threshold=4.5)).any()
    assert not accel_sign_change(trajs, speed, EventConfig(accel_eps=2.0)).any()


def _case():
    expert = np.stack([BRAKE, CRUISE, WOBBLE, MILD, BRAKE])
    plan = np.stack([BRAKE, BRAKE, CRUISE, CRUISE, CRUISE])
    return plan, expert, np.full(5, V0)


def test_event_metrics_by_hand():
    plan, expert, speed = _case()
    arrays = event_arrays(plan, expert, speed)
    assert arrays["expert_brakes"].tolist() == [True, False, False, False, True]
    assert arrays["plan_brakes"].tolist() == [True, True, False, False, False]
    assert arrays["key"].tolist() == [True, False, True, False, True]  # brakes (0, 4) or sign change (2)
    m = event_metrics(arrays)
    # recall: the plan brakes on 1 of the 2 expert-braking frames (0, 4) -> 1/2
    assert m["brake_recall"] == pytest.approx(0.5)
    # false brakes: 1 of the 3 calm frames (1, 2, 3) -> 1/3
    assert m["false_brake_rate"] == pytest.approx(1 / 3)
    # balanced: (1/2 + 1 - 1/3) / 2 = 7/12
    assert m["balanced_event_score"] == pytest.approx(7 / 12)
    # key-frame L2: frame 0 plan = expert -> 0; frame 2 cruise vs wobble: y differs by 0, .4, .4, .4, .4, .4
    # -> 2/6; frame 4 cruise vs brake: 0, 1, 3, 5, 7, 9 -> 25/6; mean (0 + 2/6 + 25/6) / 3 = 1.5
    assert m["keyframe_l2"] == pytest.approx(1.5)
    assert (m["num_frames"], m["num_expert_brakes"], m["num_expert_calm"], m["num_key_frames"]) == (5, 2, 3, 3)


def test_the_bootstrap_estimands_give_the_same_point_values():
    plan, expert, speed = _case()
    arrays = {f"events/val/{k}": v for k, v in event_arrays(plan, expert, speed).items()}
    arrays["events/val/token"] = np.array([f"t{i}" for i in range(5)])
    expected = event_metrics(event_arrays(plan, expert, speed))
    for name in ("brake_recall", "false_brake_rate", "balanced_event_score", "keyframe_l2"):
        data = metric_data(arrays, f"events/val/{name}")
        assert point(data.estimand())["value"] == pytest.approx(expected[name])
    assert metric_data(arrays, "events/val/brake_recall").frames() == 2


def test_incomplete_expert_futures_are_left_out_and_bad_shapes_are_named():
    plan, expert, speed = _case()
    mask = np.ones((5, 6), bool)
    mask[4, 5] = False  # the missed brake of frame 4 no longer counts
    m = event_metrics(event_arrays(plan, expert, speed, mask))
    assert m["brake_recall"] == pytest.approx(1.0) and m["num_frames"] == 4
    with pytest.raises(ValueError, match=r"plan has shape \(5, 5, 2\)"):
        event_arrays(plan[:, :5], expert, speed)


def test_a_perfect_planner_scores_one_and_zero():
    _, expert, speed = _case()
    m = event_metrics(event_arrays(expert, expert, speed))
    assert (m["brake_recall"], m["false_brake_rate"], m["balanced_event_score"], m["keyframe_l2"]) == (1.0, 0.0, 1.0, 0.0)
