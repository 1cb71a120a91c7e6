"""Splitting metrics by command and by context."""

import numpy as np
import pytest
from test_eval_helpers import eval_sample

from causalvad.eval.grouping import group_indices, mean_by_group, planning_by_group
from causalvad.eval.planning import planning_per_frame

T = np.arange(1, 7) * 0.5


def test_command_split_and_planning_by_group():
    straight = np.stack([np.zeros(6), 4 * T], axis=1)
    right = np.stack([T * 2, 4 * T], axis=1)       # final x = 6 -> right
    left = np.stack([-T * 2, 4 * T], axis=1)       # final x = -6 -> left
    samples = [eval_sample("s", ego_future=straight, context={"split": "val", "road": {"intersection": False}}),
               eval_sample("r", ego_future=right, context={"split": "val", "road": {"intersection": True}}),
               eval_sample("l", ego_future=left, context={"split": "cf", "road": {"intersection": True}})]
    assert [s.command for s in samples] == [2, 0, 1]
    groups = group_indices(samples, "command")
    assert list(groups) == ["ST", "LR"]
    assert groups["ST"].tolist() == [0] and groups["LR"].tolist() == [1, 2]
    assert {k: v.tolist() for k, v in group_indices(samples, "command_name").items()} == {"right": [1], "left": [2], "straight": [0]}
    plans = np.stack([s.ego_future + [0.0, 1.0 * i] for i, s in enumerate(samples)])  # L2 = 0, 1, 2
    per = planning_per_frame(plans, samples)
    by_cmd = planning_by_group(per, samples, "command")
    assert by_cmd["ST"]["L2"]["avg"] == pytest.approx(0.0)
    assert by_cmd["LR"]["L2"]["avg"] == pytest.approx(1.5)
    assert by_cmd["LR"]["num_frames"] == 2
    by_road = planning_by_group(per, samples, "road.intersection")
    assert set(by_road) == {"False", "True"} and by_road["True"]["L2"]["avg"] == pytest.approx(1.5)
    assert mean_by_group(np.array([1.0, 2.0, 4.0]), group_indices(samples, "split")) == {"val": 1.5, "cf": 4.0}


def test_missing_context_keys():
    samples = [eval_sample("a", context={"x": 1}), eval_sample("b", context={})]
    assert {k: v.tolist() for k, v in group_indices(samples, "x").items()} == {"1": [0], "<missing>": [1]}
    with pytest.raises(KeyError, match="no sample has context key"):
        group_indices(samples, "weather")
