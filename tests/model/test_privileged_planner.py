"""The privileged planner (model.arch=privileged): it overfits 8 samples, reads its tokens
(agent history included), and takes SCIS (IDM) at VAD's sites with every module learning."""

import numpy as np
import pytest
import torch

from causalvad.data.batch import collate
from causalvad.engine.build import build_model, loss_function
from causalvad.engine.run_config import run_preset
from causalvad.model.predictions import decode
from causalvad.model.toy_samples import toy_batch, toy_sample
from causalvad.scis.dictionary import ConfounderDictionary

D = 32  # privileged-smoke's embed_dim


def _dictionary(k=(10, 3, 6)):
    g = torch.Generator().manual_seed(1)
    return ConfounderDictionary(Z_o=torch.randn(k[0], D, generator=g), Z_m=torch.randn(k[1], D, generator=g),
                                Z_a=torch.randn(k[2], D, generator=g), algorithm="kmeans++", seed=0, checkpoint_hash="h")


def test_privileged_smoke_overfits_eight_samples():
    torch.manual_seed(0)
    cfg = run_preset("privileged-smoke", ["model.loss.plan_l1_norm=commanded_valid"])
    model = build_model(cfg)
    loss_fn = loss_function(cfg)
    batch = toy_batch(8)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    history = []
    for _ in range(150):
        terms = loss_fn(model(batch.inputs), batch.targets)
        opt.zero_grad()
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()
        history.append({k: v.item() for k, v in terms.items()})
    first, last = history[0], history[-1]
    assert last["plan_imitation"] < first["plan_imitation"] / 10, (first, last)
    assert last["motion_reg"] < first["motion_reg"] / 5, (first, last)
    model.eval()
    with torch.no_grad():
        plan = model(batch.inputs).plan
    l2 = (plan - batch.targets.ego_future).norm(dim=-1).mean()
    assert l2 < 0.3, float(l2)


def test_outputs_hold_the_ground_truth_perception_in_fixed_nearest_first_slots():
    cfg = run_preset("privileged-smoke")  # 16 agent slots, 8 map slots
    model = build_model(cfg).eval()
    batch = collate([toy_sample(0, num_boxes=3), toy_sample(1, num_boxes=20)])
    with torch.no_grad():
        out = model(batch.inputs)
        pred = decode(out)
    t, rows = batch.targets, out.agent_rows
    assert pred.det_boxes.shape == (2, 16, 7) and pred.map_polylines.shape == (2, 8, 20, 2) and rows.shape == (2, 16)
    assert (rows[0, 3:] == -1).all() and (rows[1] >= 0).all()  # 3 agents padded to 16; 20 cut to the 16 nearest
    filled = rows >= 0
    b = torch.arange(2)[:, None].expand_as(rows)[filled]
    assert torch.allclose(pred.det_boxes[filled], t.boxes[b, rows[filled]], atol=1e-4)
    assert torch.equal(pred.det_labels[filled], t.labels[b, rows[filled]])
    dist = t.boxes[1, :, :2].norm(dim=-1)
    assert set(rows[1].tolist()) == set(dist.argsort()[:16].tolist())
    assert (pred.det_scores[~filled] < 1e-3).all() and (pred.det_scores[filled] > 0.99).all()
    assert pred.plan.shape == (2, 6, 2) and pred.plan_all.shape == (2, 3, 6, 2)
    terms = loss_function(cfg)(out, batch.targets)  # the motion loss matches slot to row
    assert torch.isfinite(terms["total"])


def test_agent_history_reaches_the_plan_and_no_agents_is_fine():
    torch.manual_seed(0)
    model = build_model(run_preset("privileged-smoke")).eval()
    a, b = toy_sample(0), toy_sample(0)
    # a braking lead: the same present state, its past 0.5 s steps longer in b than in a
    a.agent_history = a.boxes[:, None, :2] - np.array([0.0, 2.0]) * np.arange(4, 0, -1)[None, :, None]
    b.agent_history = b.boxes[:, None, :2] - np.array([0.0, 5.0]) * np.arange(4, 0, -1)[None, :, None]
    with torch.no_grad():
        pa, pb = model(collate([a]).inputs).plan, model(collate([b]).inputs).plan
        assert collate([a]).inputs.privileged.agent_history.shape == (1, 3, 4, 2)
        assert not torch.allclose(pa, pb)
        blind = build_model(run_preset("privileged-smoke", ["model.privileged.read_history=false"])).eval()
        blind.load_state_dict(model.state_dict())
        assert torch.equal(blind(collate([a]).inputs).plan, blind(collate([b]).inputs).plan)
        empty = toy_sample(2, num_boxes=0)
        out = model(collate([empty]).inputs)
    assert torch.isfinite(out.plan).all()


def test_scis_idm_at_the_sites_every_module_gets_a_gradient():
    torch.manual_seed(0)
    cfg = run_preset("privileged-smoke", ["scis.mode=idm", "scis.num_heads=4"])
    model = build_model(cfg, _dictionary())
    from causalvad.scis.idm import IDM

    sites = ("objects_before_motion", "map_before_motion", "agents_before_planning", "map_before_planning")
    assert all(isinstance(model.sites.get(s), IDM) for s in sites)
    batch = toy_batch(4)
    loss_function(cfg)(model(batch.inputs), batch.targets)["total"].backward()
    for site in sites:
        for name, p in model.sites.get(site).named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, (site, name)


@pytest.mark.parametrize("mode", ["pdm", "both"])
def test_pdm_is_refused_with_the_reason(mode):
    cfg = run_preset("privileged-smoke", [f"scis.mode={mode}", "scis.num_heads=4"])
    with pytest.raises(ValueError, match="no logits for PDM"):
        build_model(cfg, _dictionary())


def test_the_dictionary_collector_reads_its_sites(tmp_path):
    from causalvad.scis.collect import collect_queries
    from causalvad.scis.config import SCISConfig

    model = build_model(run_preset("privileged-smoke"))
    got = collect_queries(model, [toy_batch(2), toy_batch(3)], SCISConfig(collect="confident"), tmp_path, progress=False)
    assert got.objects.shape == (15, D)  # 5 samples x 3 agents, every one confident (GT); padded slots dropped
    assert got.map.shape == (15, D) and got.agents.shape == (15, D)  # an agent is kept by its object slot's confidence


def test_agent_history_is_optional_in_the_contract_and_survives_the_store(tmp_path):
    from causalvad.data.store import StoreWriter, open_store

    with_past = [toy_sample(i) for i in range(2)]
    for s in with_past:
        s.agent_history = s.boxes[:, None, :2] - s.velocities[:, None] * (0.5 * np.arange(4, 0, -1))[None, :, None]
        s.validate()
    writer = StoreWriter(tmp_path, "train", {"test": True}, num_shards=1)
    writer.write_shard(0, with_past)
    writer.finish()
    back = open_store(tmp_path, "train")
    assert all(np.array_equal(back[i].agent_history, with_past[i].agent_history) for i in range(2))
    assert toy_sample(3).agent_history is None  # producers without agent tracks leave it out
    bad = toy_sample(4)
    bad.agent_history = np.zeros((len(bad.boxes), 2, 2))
    with pytest.raises(ValueError, match="field 'agent_history' must be finite float"):
        bad.validate()
    mixed = [toy_sample(5), with_past[0]]
    writer = StoreWriter(tmp_path, "val", {"test": True}, num_shards=1)
    with pytest.raises(ValueError, match="'agent_history' is set on some samples"):
        writer.write_shard(0, mixed)


def test_profile_counts_and_times_it_with_idm_as_its_causalvad():
    from causalvad.engine.profile import profile

    result = profile(run_preset("privileged-smoke"), repeats=1, warmup=0)
    assert result["arch"] == "privileged" and result["overhead"]["parameters"] > 0
    assert set(result["VAD"]["parameters"]) >= {"tokens", "encoder", "planning", "total"}
