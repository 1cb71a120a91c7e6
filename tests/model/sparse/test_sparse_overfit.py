"""A smoke SparseDrive (and SparseDrive-I) overfits a handful of hand-built samples: the planning
L1 of the chosen plan falls near zero under ``sparse_loss``.

The collision-aware rescoring is off here (``collision_threshold`` above 1): the toy samples' expert
drives straight through their random boxes, and the rescoring rightly refuses the candidate that
imitates it once the boxes are detected (test_sparse_selection.py checks that choice)."""

import pytest
import torch

from causalvad.engine.run_config import run_preset
from causalvad.engine.build import build_model, loss_function
from causalvad.model.toy_samples import toy_batch


def overfit(overrides, steps):
    torch.manual_seed(0)
    cfg = run_preset("sparse-smoke", ["model.sparse.collision_threshold=1.1", *overrides])
    model = build_model(cfg)
    loss_fn = loss_function(cfg)
    batch = toy_batch(4)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    l1 = []
    for _ in range(steps):
        out = model(batch.inputs)
        terms = loss_fn(out, batch.targets)
        opt.zero_grad()
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()
        l1.append(float((out.plan.detach() - batch.targets.ego_future).abs().mean()))
    model.eval()
    with torch.no_grad():
        final = float((model(batch.inputs).plan - batch.targets.ego_future).abs().mean())
    return l1[0], final


def test_sparsedrive_overfits_a_few_samples():
    first, last = overfit([], 200)
    print("plan L1 (m)", round(first, 3), "->", round(last, 3))
    assert first > 2.0 and last < 0.15


@pytest.mark.slow
def test_sparsedrive_i_overfits_a_few_samples():
    first, last = overfit(["model.sparse.plan_stages=3"], 200)
    assert first > 2.0 and last < 0.15
