"""Ego-velocity perturbation touches exactly the documented fields; context noise only its site."""

import numpy as np
import pytest
import torch
from test_eval_helpers import eval_sample
from torch import nn

from causalvad.data.batch import collate
from causalvad.eval.evaluate import parse_context_noise, parse_perturb
from causalvad.eval.robustness import (
    ContextNoise,
    EgoVelocityPerturbation,
    context_noise,
    perturb_ego_velocity,
)
from causalvad.model.sites import QUERY_SITES, Sites


def _inputs():
    moving = eval_sample("m", ego_status=[3.0, 4.0, 0.7, -0.2, 0.05], ego_history=np.arange(8.0).reshape(4, 2))
    moving.can_bus[:] = np.arange(18.0) + 1.0
    standing = eval_sample("s", ego_status=[0.0, 0.0, 0.1, 0.0, 0.0])
    standing.can_bus[:] = 0.0
    return collate([moving, standing]).inputs


def test_factor_scales_exactly_the_velocity_fields():
    inputs = _inputs()
    before = {k: v.clone() for k, v in vars(inputs).items() if isinstance(v, torch.Tensor)}
    out = perturb_ego_velocity(inputs, factor=0.5)
    for k, v in before.items():  # the input is not modified
        assert torch.equal(getattr(inputs, k), v)
    assert torch.allclose(out.ego_status[:, 0:2], before["ego_status"][:, 0:2] * 0.5)
    assert torch.equal(out.ego_status[:, 2:], before["ego_status"][:, 2:])
    assert torch.allclose(out.can_bus[:, 13:16], before["can_bus"][:, 13:16] * 0.5)
    assert torch.allclose(out.can_bus[:, 0:3], before["can_bus"][:, 0:3] * 0.5)
    untouched = [i for i in range(18) if not (0 <= i < 3 or 13 <= i < 16)]
    assert torch.equal(out.can_bus[:, untouched], before["can_bus"][:, untouched])
    assert torch.equal(out.ego_history, before["ego_history"])
    for k in ("command", "ego_pose", "scene_start", "raster"):
        assert torch.equal(getattr(out, k), before[k])
    zero = perturb_ego_velocity(inputs, factor=0.0)
    assert torch.count_nonzero(zero.ego_status[:, 0:2]) == 0 and torch.count_nonzero(zero.can_bus[:, 13:16]) == 0
    keep_delta = perturb_ego_velocity(inputs, config=EgoVelocityPerturbation(factor=1.5, scale_translation_delta=False))
    assert torch.equal(keep_delta.can_bus[:, 0:3], before["can_bus"][:, 0:3])
    with_history = perturb_ego_velocity(inputs, config=EgoVelocityPerturbation(factor=1.5, scale_history=True))
    assert torch.allclose(with_history.ego_history, before["ego_history"] * 1.5)


def test_fixed_speed_keeps_direction_and_points_a_standing_ego_forward():
    inputs = _inputs()
    out = perturb_ego_velocity(inputs, fixed_mps=100.0)
    assert out.ego_status[0, 0:2].tolist() == pytest.approx([60.0, 80.0])      # (3, 4) direction
    assert out.ego_status[1, 0:2].tolist() == pytest.approx([0.0, 100.0])      # standing: +y forward
    cb = inputs.can_bus[0, 13:16]
    assert out.can_bus[0, 13:16].tolist() == pytest.approx((cb / cb.norm() * 100).tolist())
    assert out.can_bus[1, 13:16].tolist() == pytest.approx([100.0, 0.0, 0.0])  # can_bus x forward
    d = inputs.can_bus[0, 0:3]
    assert out.can_bus[0, 0:3].tolist() == pytest.approx((d / d.norm() * 50).tolist(), rel=1e-5)  # 100 m/s x 0.5 s
    assert out.can_bus[1, 0:3].tolist() == [0.0, 0.0, 0.0]                      # scene start stays 0
    assert torch.equal(out.ego_status[:, 2:], inputs.ego_status[:, 2:])


def test_the_parsers_the_cli_uses():
    assert parse_perturb("ego_velocity=0.5") == {"factor": 0.5}
    assert parse_perturb("ego_velocity=100mps") == {"fixed_mps": 100.0}
    assert parse_perturb(None) is None
    with pytest.raises(ValueError, match="ego_velocity"):
        parse_perturb("speed=2")
    assert parse_context_noise("agent=0.7") == {"target": "agent", "magnitude": 0.7}
    assert parse_context_noise("map=0.5") == {"target": "map", "magnitude": 0.5}
    with pytest.raises(ValueError, match="agent=MAGNITUDE or map=MAGNITUDE"):
        parse_context_noise("ego=0.5")
    with pytest.raises(ValueError, match="exactly one"):
        EgoVelocityPerturbation()


class TinyModel(nn.Module):
    def __init__(self):
        super().__init__()
        self.sites = Sites()

    def forward(self, x):
        return {name: self.sites.get(name)(x) for name in QUERY_SITES}


def test_context_noise_changes_only_its_site_with_the_documented_magnitude_and_restores_it():
    torch.manual_seed(0)
    model = TinyModel()
    x = torch.randn(2, 300, 64) * torch.tensor([1.0, 3.0]).view(2, 1, 1) + 5.0
    original = model.sites.get("agents_before_planning")
    with context_noise(model, "agent", magnitude=0.7, seed=3) as wrapper:
        out = model(x)
    assert model.sites.get("agents_before_planning") is original
    for name in QUERY_SITES:
        if name != "agents_before_planning":
            assert torch.equal(out[name], x)
    noise = out["agents_before_planning"] - x
    std = x.reshape(2, -1).std(dim=1, unbiased=False)
    for b in range(2):
        bound = 0.7 * std[b]
        assert noise[b].abs().max() <= bound * (1 + 1e-5)
        assert noise[b].abs().max() >= 0.99 * bound            # uniform over [-bound, bound]
        assert noise[b].mean().abs() < 0.02 * bound
    assert isinstance(wrapper, ContextNoise)
    with context_noise(model, "agent", magnitude=0.7, seed=3):
        again = model(x)["agents_before_planning"]
    assert torch.equal(again, out["agents_before_planning"])   # same seed, same noise
    with context_noise(model, "map", magnitude=0.5, seed=4):
        out_map = model(x)
    assert torch.equal(out_map["agents_before_planning"], x)
    assert not torch.equal(out_map["map_before_planning"], x)
    assert not torch.equal(out_map["map_before_planning"] - x, noise)


def test_context_noise_enters_before_the_wrapped_module_and_restores_on_error():
    model = TinyModel()
    scis = nn.Linear(8, 8)
    model.sites.set("map_before_planning", scis)
    x = torch.randn(1, 5, 8)
    wrapper = ContextNoise(scis, 0.9, seed=1, where="input")
    expected_noise = ContextNoise(scis, 0.9, seed=1).noise_like(x)
    assert torch.allclose(wrapper(x), scis(x + expected_noise))
    with pytest.raises(RuntimeError):
        with context_noise(model, "map", 0.9):
            raise RuntimeError("boom")
    assert model.sites.get("map_before_planning") is scis
    with pytest.raises(ValueError, match="target"):
        with context_noise(model, "ego", 0.5):
            pass
