"""Ego-status dropout (train.ego_dropout): what it zeroes, how often, and that training uses it."""

import pytest
import torch
from sample_factory import make_sample

from causalvad.engine.run_config import run_preset
from causalvad.data.batch import collate
from causalvad.data.store import StoreWriter
from causalvad.engine.ego_dropout import CAN_BUS_MOTION, drop_ego_status, ego_dropout_mask
from causalvad.engine.train import train


def test_drop_zeroes_only_the_motion_signals_of_dropped_samples():
    inputs = collate([make_sample(i, speed=4.0 + i) for i in range(3)]).inputs
    inputs = inputs.replace(can_bus=torch.arange(3 * 18, dtype=torch.float32).reshape(3, 18) + 1.0)
    out = drop_ego_status(inputs, torch.tensor([False, True, False]))
    assert torch.equal(out.ego_status[[0, 2]], inputs.ego_status[[0, 2]])
    assert torch.equal(out.can_bus[[0, 2]], inputs.can_bus[[0, 2]])
    assert torch.count_nonzero(out.ego_status[1]) == 0
    assert torch.count_nonzero(out.can_bus[1, CAN_BUS_MOTION]) == 0
    # orientation (quaternion 3:7, yaw 16) is the pose, not the status: kept
    assert torch.equal(out.can_bus[1, [3, 4, 5, 6, 16]], inputs.can_bus[1, [3, 4, 5, 6, 16]])
    assert sorted(CAN_BUS_MOTION + [3, 4, 5, 6, 16]) == list(range(18))


def test_mask_rate_and_determinism():
    masks = torch.stack([ego_dropout_mask(64, 0.3, seed=1, step=s) for s in range(200)])
    assert masks.float().mean().item() == pytest.approx(0.3, abs=0.02)  # 12,800 draws: 4 std errors = 0.016
    assert torch.equal(ego_dropout_mask(64, 0.3, 1, 7), masks[7])
    assert not torch.equal(ego_dropout_mask(64, 0.3, 2, 7), masks[7])
    assert not ego_dropout_mask(8, 0.0, 0, 0).any() and ego_dropout_mask(8, 1.0, 0, 0).all()
    with pytest.raises(ValueError, match="ego_dropout"):
        ego_dropout_mask(8, 1.5, 0, 0)


def test_training_reads_dropped_inputs(tmp_path, monkeypatch):
    writer = StoreWriter(tmp_path / "store", "train", {"test": True}, num_shards=1)
    writer.write_shard(0, [make_sample(i, scene=f"s{i}", speed=3.0 + i) for i in range(4)])
    writer.finish()
    seen = []
    import causalvad.engine.train as engine_train

    real = engine_train.drop_ego_status

    def spy(inputs, dropped):
        out = real(inputs, dropped)
        seen.append(out.ego_status.abs().sum(dim=1))
        return out

    monkeypatch.setattr(engine_train, "drop_ego_status", spy)
    cfg = run_preset("smoke", ["train.max_steps=2", "train.batch_size=2", "train.threads=1", "train.ego_dropout=1.0"])
    train(cfg, tmp_path / "store", tmp_path / "run", progress=False)
    assert len(seen) == 2 and all(torch.count_nonzero(s) == 0 for s in seen)
    with pytest.raises(ValueError, match="train.ego_dropout"):
        train(run_preset("smoke", ["train.ego_dropout=2"]), tmp_path / "store", tmp_path / "bad", progress=False)
