"""Reliance through the planning sites, on a smoke-trained VAD: swaps, zeroing, restoring; and on
planners that call a site several times per forward (a hand-made two-call toy, SparseDrive-I)."""

import numpy as np
import pytest
import torch
from audit_pairs import smoke_world_and_run
from torch import nn

from causalvad.audit.agent_use import agent_use
from causalvad.audit.reliance import (
    SITE_OF,
    displacement,
    plans_with_site_inputs,
    record_site_inputs,
    scene_derangement,
    site_reliance,
)
from causalvad.engine.run_config import run_preset
from causalvad.data.batch import collate
from causalvad.data.store import open_store
from causalvad.engine.build import build_model
from causalvad.engine.inference import load_trained
from causalvad.model.sites import Sites


@pytest.fixture(scope="module")
def model_and_val(tmp_path_factory):
    world, run = smoke_world_and_run(tmp_path_factory.mktemp("reliance"))
    model, _, _ = load_trained(run / "last.pt")
    return model, open_store(world, "val")


def test_the_derangement_never_stays_in_a_scene_and_is_seeded():
    scenes = ["a"] * 4 + ["b"] * 3 + ["c"] * 2 + ["d"]
    for seed in range(20):
        p = scene_derangement(scenes, seed=seed)
        assert sorted(p.tolist()) == list(range(10))
        assert all(scenes[j] != scenes[i] for i, j in enumerate(p))
    assert np.array_equal(scene_derangement(scenes, 5), scene_derangement(scenes, 5))
    assert any(not np.array_equal(scene_derangement(scenes, 0), scene_derangement(scenes, s)) for s in range(1, 5))
    assert scene_derangement(["a", "a", "b", "b"]).tolist() != [0, 1, 2, 3]
    with pytest.raises(ValueError, match="scene 'a' holds 3 of 5 frames"):
        scene_derangement(["a", "a", "a", "b", "c"])


def test_swapping_with_the_identity_moves_nothing_and_sites_come_back(model_and_val):
    model, val = model_and_val
    originals = {name: model.sites.get(name) for name in SITE_OF.values()}
    clean, banks = record_site_inputs(model, val)
    assert banks["agents"].shape[:2] == (len(val), 1) and banks["map"].shape[:2] == (len(val), 1)  # VAD: one call each
    for target in SITE_OF:
        same = plans_with_site_inputs(model, val, target, banks[target], np.arange(len(val)))
        assert np.array_equal(displacement(clean["plan"], same), np.zeros(len(val)))
    assert all(model.sites.get(name) is module for name, module in originals.items())


def test_swaps_and_zeros_move_the_plan(model_and_val):
    model, val = model_and_val
    perm = scene_derangement([s.scene for s in val], seed=0)
    result = site_reliance(model, val, perm)
    assert set(result["displacement"]) == {"agents_swap", "agents_zero", "map_swap", "map_zero"}
    for kind, d in result["displacement"].items():
        assert d.shape == (len(val),) and np.all(d >= 0) and d.mean() > 0, kind
    # without a permutation (one scene holds most frames) only the zeroing runs, and it is the same
    alone = site_reliance(model, val, None)["displacement"]
    assert set(alone) == {"agents_zero", "map_zero"}
    assert np.array_equal(alone["map_zero"], result["displacement"]["map_zero"])


class Spy(nn.Module):
    """Stands where a SCIS module would: records what the site receives."""

    def __init__(self, inner):
        super().__init__()
        self.inner, self.seen = inner, []

    def forward(self, q):
        self.seen.append(q.clone())
        return self.inner(q)


def test_a_module_at_the_site_sees_the_swapped_queries_and_errors_restore_the_site(model_and_val):
    model, val = model_and_val
    name = SITE_OF["agents"]
    original = model.sites.get(name)
    spy = Spy(original)
    model.sites.set(name, spy)
    try:
        _, banks = record_site_inputs(model, val)
        spy.seen.clear()
        perm = np.roll(np.arange(len(val)), 3)
        plans_with_site_inputs(model, val, "agents", banks["agents"], perm)
        assert torch.equal(torch.cat(spy.seen), banks["agents"][perm, 0])
        with pytest.raises(RuntimeError, match="do not fit"):
            plans_with_site_inputs(model, val, "agents", banks["agents"][:, :, :1], perm)
        assert model.sites.get(name) is spy
    finally:
        model.sites.set(name, original)


def frame_value(inputs) -> torch.Tensor:
    """(B,) a number per frame (its raster's mean), what the toy below plans from."""
    return inputs.raster.float().mean((1, 2, 3))


class TwoReads(nn.Module):
    """A temporal toy planner on VAD's outputs that reads the agents site twice per forward: with
    c the frame's value, A1 = agents(c), A2 = agents(2c), M = map(3c) (constant (B, 3, 4) queries)
    and every plan step is (u, 0), u = mean A1 + 10 mean A2 + 100 mean M (clean: 321 c)."""

    temporal = True  # predict runs scenes side by side: call order is not store order

    def __init__(self, vad):
        super().__init__()
        self.vad, self.sites = vad, Sites()

    def forward(self, inputs, prev_bev=None):
        import dataclasses

        out = self.vad(inputs)
        c = frame_value(inputs)[:, None, None].expand(-1, 3, 4)
        a1, a2 = self.sites.agents_before_planning(c), self.sites.agents_before_planning(2 * c)
        m = self.sites.map_before_planning(3 * c)
        u = a1.mean((1, 2)) + 10 * a2.mean((1, 2)) + 100 * m.mean((1, 2))
        return dataclasses.replace(out, plan=torch.stack([u, torch.zeros_like(u)], -1)[:, None].expand(-1, 6, -1))


def test_an_intervention_applies_at_every_call_of_the_site(model_and_val):
    model, val = model_and_val
    toy = TwoReads(model).eval()
    c = np.array([frame_value(collate([val[i]]).inputs).item() for i in range(len(val))], np.float64)
    assert len(np.unique(c)) == len(val)
    perm = scene_derangement([s.scene for s in val], seed=0)
    result = site_reliance(toy, val, perm)
    assert np.allclose(result["predictions"]["plan"][:, 0, 0], 321 * c, rtol=1e-5)
    d = result["displacement"]
    # both agent calls replaced: zeroing removes 1 + 10·2 = 21 c (one call alone: c or 20 c), the map 300 c;
    # a swap feeds call k the donor's call k (c_j, 2 c_j), so u' - u = 21 (c_j - c_i)
    assert np.allclose(d["agents_zero"], 21 * np.abs(c), rtol=1e-4)
    assert np.allclose(d["map_zero"], 300 * np.abs(c), rtol=1e-4)
    assert np.allclose(d["agents_swap"], 21 * np.abs(c - c[perm]), rtol=1e-4, atol=1e-6)
    assert np.allclose(d["map_swap"], 300 * np.abs(c - c[perm]), rtol=1e-4, atol=1e-5)
    _, banks = record_site_inputs(toy, val)
    assert banks["agents"].shape == (len(val), 2, 3, 4) and banks["map"].shape == (len(val), 1, 3, 4)
    assert np.allclose(banks["agents"][:, 1, 0, 0].numpy(), 2 * c, rtol=1e-5)  # by store frame, not call order
    with pytest.raises(RuntimeError, match="called 2 times in forward 0, only 1 were recorded"):
        plans_with_site_inputs(toy, val, "agents", banks["agents"][:, :1], perm)
    assert all(toy.sites.get(name).__class__.__name__ == "IdentityQuerySite" for name in SITE_OF.values())


@pytest.mark.parametrize("overrides, agent_calls", [(["model.sparse.plan_stages=2"], 2),
                                                    (["model.sparse.motion_layers=2", "model.sparse.plan_stages=2"], 3)])
def test_sparsedrive_i_is_audited_through_every_call(model_and_val, overrides, agent_calls):
    _, val = model_and_val
    torch.manual_seed(0)
    sparse = build_model(run_preset("sparse-smoke", overrides)).eval()
    clean, banks = record_site_inputs(sparse, val)
    assert banks["agents"].shape[:2] == (len(val), agent_calls) and banks["map"].shape[:2] == (len(val), 1)
    for target in SITE_OF:  # replaying every call's own queries is the clean pass, bit for bit
        same = plans_with_site_inputs(sparse, val, target, banks[target], np.arange(len(val)))
        assert np.array_equal(same, clean["plan"])
    result = site_reliance(sparse, val, scene_derangement([s.scene for s in val], seed=0))
    assert set(result["displacement"]) == {"agents_swap", "agents_zero", "map_swap", "map_zero"}
    for kind, d in result["displacement"].items():
        assert d.shape == (len(val),) and np.all(np.isfinite(d)) and np.all(d >= 0), kind
    assert np.array_equal(result["predictions"]["plan"], clean["plan"])
    use = agent_use(sparse, val)
    assert use["removed_m"].shape == (len(val),)
