"""A smoke VAD overfits a handful of hand-built samples: the total loss falls by a large factor."""

import dataclasses

import torch

from causalvad.model import VAD, model_preset, vad_loss
from causalvad.model.toy_samples import toy_batch


def test_smoke_model_overfits_a_few_samples():
    torch.manual_seed(0)
    # capacity, not loss weighting: the old planning L1 (VAD's all-heads mean is 3x smaller and learns slower)
    cfg = model_preset("smoke")
    cfg.loss = dataclasses.replace(cfg.loss, plan_l1_norm="commanded_valid")
    model = VAD(cfg)
    batch = toy_batch(4)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    history = []
    for step in range(120):
        terms = vad_loss(model(batch.inputs), batch.targets, cfg.loss)
        opt.zero_grad()
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()
        history.append({k: v.item() for k, v in terms.items()})
    first, last = history[0], history[-1]
    print({k: (round(first[k], 3), round(last[k], 3)) for k in first})
    assert last["total"] < first["total"] / 5
    assert last["plan_imitation"] < first["plan_imitation"] / 5
    assert last["map_pts"] < first["map_pts"] / 3
