"""Key-frame weighting (train.keyframe_weight): the action change by hand, the weights, the loss, training."""

import json
import math

import pytest
import torch
from sample_factory import make_sample

from causalvad.data.store import StoreWriter
from causalvad.engine.keyframe_weight import action_change, keyframe_weights
from causalvad.engine.run_config import run_preset
from causalvad.engine.train import train
from causalvad.model.losses import planning_imitation

ALL_VALID = torch.ones(1, 6, dtype=torch.bool)


def _straight(speeds) -> torch.Tensor:
    """(1,6,2): the ego drives along +y at the given speed (m/s) in each 0.5 s step."""
    y = torch.cumsum(torch.tensor(speeds, dtype=torch.float32) * 0.5, dim=0)
    return torch.stack([torch.zeros(6), y], dim=-1)[None]


def _status(v=10.0, ay=0.0, yaw_rate=0.0) -> torch.Tensor:
    return torch.tensor([[0.0, v, 0.0, ay, yaw_rate]])


def test_keeping_the_action_is_no_change_and_braking_is_its_deceleration():
    assert action_change(_status(), _straight([10] * 6), ALL_VALID).item() == pytest.approx(0.0, abs=1e-5)
    # already braking at 2 m/s^2 and braking on: the copycat predictor is right
    braking = _straight([10, 9, 8, 7, 6, 5])
    assert action_change(_status(ay=-2.0), braking, ALL_VALID).item() == pytest.approx(0.0, abs=1e-4)
    # calm now, braking in the future: (9 - 10) / 0.5 = -2 m/s^2 of change
    assert action_change(_status(), braking, ALL_VALID).item() == pytest.approx(2.0, abs=1e-4)


def test_a_turn_counts_speed_times_the_yaw_rate_change_and_invalid_futures_count_nothing():
    heading = math.radians(10.0)  # the second step turns 10 degrees left at 10 m/s
    future = torch.tensor([[[0.0, 5.0], [-5 * math.sin(heading), 5 + 5 * math.cos(heading)]] + [[0.0, 0.0]] * 4])
    expected = 10.0 * heading / 0.5  # s_1 x (yaw-rate change) m/s^2
    assert action_change(_status(), future, ALL_VALID).item() == pytest.approx(expected, rel=1e-4)
    assert action_change(_status(yaw_rate=heading / 0.5), future, ALL_VALID).item() == pytest.approx(0.0, abs=1e-3)
    invalid = ALL_VALID.clone()
    invalid[0, 1] = False
    assert action_change(_status(), future, invalid).item() == 0.0


def test_weights_average_one_and_grow_with_the_change_to_the_cap():
    status = _status().repeat(3, 1)
    futures = torch.cat([_straight([10] * 6), _straight([10, 9, 8, 7, 6, 5]), _straight([10, 0, 0, 0, 0, 0])])
    w = keyframe_weights(status, futures, ALL_VALID.repeat(3, 1), strength=1.0, scale=1.0, cap=5.0)
    raw = torch.tensor([1.0, 3.0, 6.0])  # changes 0, 2 and 20 (capped at 5) m/s^2
    assert torch.allclose(w, raw / raw.mean()) and w.mean().item() == pytest.approx(1.0)


def test_the_imitation_loss_is_the_weighted_mean():
    plan, gt = torch.zeros(2, 6, 2), torch.zeros(2, 6, 2)
    plan[0] += 1.0  # frame 0 is off by 1 m in both coordinates at every step; frame 1 is exact
    mask = torch.ones(2, 6, dtype=torch.bool)
    assert planning_imitation(plan, gt, mask, "positions").item() == pytest.approx(0.5)
    weighted = planning_imitation(plan, gt, mask, "positions", weight=torch.tensor([1.5, 0.5]))
    assert weighted.item() == pytest.approx(0.75)


def test_training_weights_the_imitation_loss(tmp_path):
    writer = StoreWriter(tmp_path / "store", "train", {"test": True}, num_shards=1)
    samples = [make_sample(i, scene=f"s{i}", speed=3.0 + i) for i in range(4)]
    for s in samples[:2]:  # braking hard now while the future keeps its speed: a large action change
        s.ego_status = s.ego_status + [0.0, 0.0, 0.0, -4.0, 0.0]
    writer.write_shard(0, samples)
    writer.finish()
    losses = {}
    for strength in (0.0, 5.0):
        cfg = run_preset("smoke", ["train.max_steps=1", "train.batch_size=4", "train.threads=1",
                                   f"train.keyframe_weight={strength}"])
        train(cfg, tmp_path / "store", tmp_path / f"run{strength}", progress=False)
        first = json.loads((tmp_path / f"run{strength}" / "log.jsonl").read_text().splitlines()[0])
        losses[strength] = first["loss/plan_imitation"]
    assert losses[0.0] != pytest.approx(losses[5.0])
    with pytest.raises(ValueError, match="train.keyframe_scale"):
        train(run_preset("smoke", ["train.keyframe_scale=0"]), tmp_path / "store", tmp_path / "bad", progress=False)
