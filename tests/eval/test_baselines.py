"""Constant-velocity and EgoMLP baselines."""

import numpy as np
import pytest
import torch
from test_eval_helpers import eval_sample

from causalvad.data.batch import collate
from causalvad.eval.baselines import (
    ConstantVelocity,
    EgoMLPConfig,
    load_ego_mlp,
    plan_samples,
    save_ego_mlp,
    train_ego_mlp,
)
from causalvad.eval.robustness import perturb_ego_velocity

T = np.arange(1, 7) * 0.5
PAST = -np.arange(4, 0, -1) * 0.5


def constant_velocity_world(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        v = np.array([rng.uniform(-2, 2), rng.uniform(0, 15)])
        out.append(eval_sample(f"cv{seed}-{i}", ego_future=T[:, None] * v, ego_history=PAST[:, None] * v,
                               ego_status=[v[0], v[1], 0.0, 0.0, 0.0]))
    return out


def test_constant_velocity_hand_case():
    s = eval_sample("cv", ego_status=[1.0, 4.0, 0.5, 0.0, 0.1])
    plan = ConstantVelocity().plan(collate([s]).inputs)
    assert plan.shape == (1, 6, 2)
    assert plan[0].numpy() == pytest.approx(np.array([[0.5 * k, 2.0 * k] for k in range(1, 7)]))
    zero = plan_samples(ConstantVelocity(), [s], transform=lambda x: perturb_ego_velocity(x, factor=0.0))
    assert np.all(zero == 0)


def test_ego_mlp_learns_a_constant_velocity_world_and_round_trips(tmp_path):
    train = constant_velocity_world(1500, seed=1)
    val = constant_velocity_world(200, seed=2)
    model = train_ego_mlp(train, epochs=25, seed=0, config=EgoMLPConfig(hidden=(64, 64)))
    losses = model.train_losses
    assert len(losses) == 25 and losses[-1] < 0.1 * losses[0]
    plans = plan_samples(model, val)
    truth = np.stack([s.ego_future for s in val])
    err = np.linalg.norm(plans - truth, axis=-1).mean()
    still = np.linalg.norm(truth, axis=-1).mean()
    assert err < 0.05 * still
    path = tmp_path / "ego_mlp.pt"
    save_ego_mlp(model, path)
    again = load_ego_mlp(path)
    assert np.array_equal(plan_samples(again, val), plans)
    again_cfg = again.config
    assert again_cfg.hidden == (64, 64) and again_cfg.epochs == 25


def test_ego_mlp_training_is_seeded():
    train = constant_velocity_world(200, seed=3)
    a = train_ego_mlp(train, epochs=2, seed=5, config=EgoMLPConfig(hidden=(16,)))
    b = train_ego_mlp(train, epochs=2, seed=5, config=EgoMLPConfig(hidden=(16,)))
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)


def test_bad_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        load_ego_mlp(bad)
    with pytest.raises(FileNotFoundError):
        load_ego_mlp(tmp_path / "missing.pt")
