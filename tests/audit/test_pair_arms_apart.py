"""A temporal planner reads each arm of a pair afresh (data/arms_apart.py): the arms are two draws
of one instant, so the intervened arm must not take the factual arm for its previous frame."""

from __future__ import annotations

import numpy as np
import torch

from causalvad.data.arms_apart import open_pair_split
from causalvad.data.store import open_store
from causalvad.engine.build import build_model
from causalvad.engine.inference import predict
from causalvad.engine.run_config import run_preset
from audit_pairs import braking, write_pair_store
from sample_factory import make_sample


def _temporal_model():
    model = build_model(run_preset("smoke", ["model.raster_temporal=true"])).eval()
    with torch.no_grad():  # a fresh fusion conv is zero: give the previous BEV a say
        torch.manual_seed(1)
        model.bev_encoder.fuse.weight.normal_(0.0, 0.2)
        model.bev_encoder.fuse.bias.normal_(0.0, 0.2)
    return model


def _pairs(root, scene_per_arm: bool):
    pairs = []
    for i in range(3):
        factual = make_sample(index=i, scene=f"pair-{i}")
        intervened = braking(make_sample(index=10 + i, scene=f"pair-{i}"))
        if scene_per_arm:
            factual, intervened = factual.replace(scene=f"pair-{i}-f"), intervened.replace(scene=f"pair-{i}-i")
        pairs.append((factual, intervened))
    write_pair_store(root, {"jaywalker": ("causal", pairs)})
    return root


def test_old_folders_whose_arms_share_a_scene_are_read_arm_by_arm(tmp_path):
    model = _temporal_model()
    shared = _pairs(tmp_path / "shared", scene_per_arm=False)  # as generator /2 wrote them
    apart = _pairs(tmp_path / "apart", scene_per_arm=True)
    view = open_pair_split(shared, "jaywalker")
    assert view.scene_starts().all() and len(view) == 6
    assert view[1].scene == view[1].token and view[1].context["arm"] == "intervened"
    fresh = predict(model, open_store(apart, "jaywalker"), progress=False)["plan"]
    np.testing.assert_allclose(predict(model, view, progress=False)["plan"], fresh, atol=1e-6)
    # Read as stored, each intervened arm would chain the factual arm's BEV, and its plan would differ.
    chained = predict(model, open_store(shared, "jaywalker"), progress=False)["plan"]
    np.testing.assert_allclose(chained[0::2], fresh[0::2], atol=1e-6)
    assert not np.allclose(chained[1::2], fresh[1::2], atol=1e-4)
