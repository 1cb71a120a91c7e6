"""Reliance through the planning sites, on a smoke-trained VAD: swaps, zeroing, restoring."""

import numpy as np
import pytest
import torch
from audit_pairs import smoke_world_and_run
from torch import nn

from causalvad.audit.reliance import (
    SITE_OF,
    displacement,
    plans_with_site_inputs,
    record_site_inputs,
    scene_derangement,
    site_reliance,
)
from causalvad.data.store import open_store
from causalvad.engine.inference import load_trained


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
    assert banks["agents"].shape[0] == len(val) and banks["map"].shape[0] == len(val)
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
        assert torch.equal(torch.cat(spy.seen), banks["agents"][perm])
        with pytest.raises(RuntimeError, match="do not fit"):
            plans_with_site_inputs(model, val, "agents", banks["agents"][:, :1], perm)
        assert model.sites.get(name) is spy
    finally:
        model.sites.set(name, original)
