"""attach_scis, collect_queries and build_dictionary against a small fake VAD that has
``.embed_dim``, ``.sites`` and a forward calling the six sites as the real one does."""

import os

import numpy as np
import pytest
import torch
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.model.sites import (
    SITE_NAMES,
    IdentityLogitSite,
    IdentityQuerySite,
    Sites,
)
from causalvad.scis import (
    IDM,
    PDM,
    CollectionError,
    ConfounderDictionary,
    DictionaryError,
    SCISConfig,
    attach_scis,
    build_dictionary,
    collect_queries,
)

D, Q, M = 16, 12, 5


class FakeVAD(nn.Module):
    def __init__(self, embed_dim=D, num_objects=Q, num_map=M, det_bias=0.0):
        super().__init__()
        self.embed_dim = embed_dim
        self.sites = Sites()
        self.object_embed = nn.Parameter(torch.randn(num_objects, embed_dim))
        self.map_embed = nn.Parameter(torch.randn(num_map, embed_dim))
        self.status = nn.Linear(5, embed_dim)
        self.det_head = nn.Linear(embed_dim, 10)
        self.map_head = nn.Linear(embed_dim, 3)
        nn.init.constant_(self.det_head.bias, det_bias)
        self.agent_proj = nn.Linear(embed_dim, embed_dim)
        self.plan_head = nn.Linear(2 * embed_dim, 12)

    def queries(self, inputs):
        ctx = self.status(inputs.ego_status)[:, None, :]
        return torch.tanh(self.object_embed + ctx), torch.tanh(self.map_embed - ctx)

    def forward(self, inputs):
        O, Mq = self.queries(inputs)
        det_logits = self.sites.detection_logits(O, self.det_head(O))
        map_logits = self.sites.map_logits(Mq, self.map_head(Mq))
        O2 = self.sites.objects_before_motion(O)
        M2 = self.sites.map_before_motion(Mq)
        A = self.sites.agents_before_planning(self.agent_proj(O2))
        M3 = self.sites.map_before_planning(M2)
        plan = self.plan_head(torch.cat([A.mean(1), M3.mean(1)], -1)).view(-1, 6, 2)
        return {"det_logits": det_logits, "map_logits": map_logits, "plan": plan, "agents": A}


def _inputs(B, seed):
    g = torch.Generator().manual_seed(seed)
    return Inputs(ego_status=torch.randn(B, 5, generator=g), can_bus=torch.zeros(B, 18), ego_history=torch.zeros(B, 4, 2),
                  command=torch.full((B,), 2), ego_pose=torch.zeros(B, 3, dtype=torch.float64),
                  scene_start=torch.ones(B, dtype=torch.bool))


def _dictionary(k=(4, 3, 2), width=D, hash_="h"):
    g = torch.Generator().manual_seed(1)
    return ConfounderDictionary(Z_o=torch.randn(k[0], width, generator=g), Z_m=torch.randn(k[1], width, generator=g),
                                Z_a=torch.randn(k[2], width, generator=g), algorithm="kmeans++", seed=0,
                                checkpoint_hash=hash_)


# ---------------------------------------------------------------- attach

def test_attach_both_puts_each_dictionary_at_its_site():
    torch.manual_seed(0)
    model, d = FakeVAD(), _dictionary()
    attach_scis(model, d, SCISConfig(mode="both", k=(4, 3, 2), num_heads=4))
    expected = {"detection_logits": (PDM, d.Z_o), "map_logits": (PDM, d.Z_m),
                "objects_before_motion": (IDM, d.Z_m), "map_before_motion": (IDM, d.Z_o),
                "agents_before_planning": (IDM, d.Z_m), "map_before_planning": (IDM, d.Z_a)}
    for site, (kind, Z) in expected.items():
        module = model.sites.get(site)
        assert type(module) is kind, site
        assert module.dictionary.data_ptr() == Z.data_ptr() and module.dictionary.shape == Z.shape, site
    assert model.sites.detection_logits.B_proto.shape == (4, 10)
    assert model.sites.map_logits.B_proto.shape == (3, 3)
    idms = [model.sites.get(s) for s in expected if expected[s][0] is IDM]
    assert len({id(m.cross_attention) for m in idms}) == 4  # each site its own weights
    # It trains: gradients reach every SCIS parameter, and the buffers are in the state dict.
    out = model(_inputs(3, 0))
    (out["plan"].sum() + out["det_logits"].sum() + out["map_logits"].sum()).backward()
    for site in expected:
        for name, p in model.sites.get(site).named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, (site, name)
    assert "sites.map_before_planning.dictionary" in model.state_dict()


@pytest.mark.parametrize("mode,pdm_on,idm_on", [("none", False, False), ("pdm", True, False), ("idm", False, True)])
def test_attach_modes(mode, pdm_on, idm_on):
    model = FakeVAD()
    attach_scis(model, _dictionary(), SCISConfig(mode=mode, k=(4, 3, 2), num_heads=4))
    for site in ("detection_logits", "map_logits"):
        assert isinstance(model.sites.get(site), PDM if pdm_on else IdentityLogitSite)
    for site in SITE_NAMES[2:]:
        assert isinstance(model.sites.get(site), IDM if idm_on else IdentityQuerySite)


def test_attach_checks_width_and_k_before_touching_the_sites():
    model = FakeVAD()
    with pytest.raises(DictionaryError, match="field 'embed_dim' is 32 but the model's embedding width is 16"):
        attach_scis(model, _dictionary(width=32), SCISConfig(mode="both", k=(4, 3, 2)))
    with pytest.raises(DictionaryError, match="field 'k' is \\[4, 3, 2\\]"):
        attach_scis(model, _dictionary(), SCISConfig(mode="both"))
    with pytest.raises(DictionaryError, match="needs a confounder dictionary"):
        attach_scis(model, None, SCISConfig(mode="pdm"))
    assert all(isinstance(model.sites.get(s), (IdentityLogitSite, IdentityQuerySite)) for s in SITE_NAMES)


# ---------------------------------------------------------------- collect

def _site_modules(model):
    return {s: model.sites.get(s) for s in SITE_NAMES}


def test_collection_gets_the_queries_as_they_enter_the_sites_and_restores_them(tmp_path):
    torch.manual_seed(0)
    model = FakeVAD()
    model.train()
    before = _site_modules(model)
    batches = [_inputs(3, s) for s in range(4)]
    got = collect_queries(model, batches, SCISConfig(spill_rows=40), tmp_path, progress=False)
    assert _site_modules(model) == before and model.training

    with torch.no_grad():
        O, Mq = zip(*(model.queries(b) for b in batches))
        A = [model.agent_proj(o) for o in O]
    flat = lambda xs: torch.cat(xs).reshape(-1, D).numpy()
    np.testing.assert_allclose(got.objects, flat(O), rtol=1e-6)
    np.testing.assert_allclose(got.map, flat(Mq), rtol=1e-6)
    np.testing.assert_allclose(got.agents, flat(A), rtol=1e-6, atol=1e-7)
    assert isinstance(got.objects, np.memmap)
    assert got.counts["samples"] == 12 and got.counts["objects_kept"] == 12 * Q and got.counts["map_seen"] == 12 * M
    # Streaming: rows go to disk whenever 40 are buffered, so the buffer never holds a whole set.
    # Objects come 36 a batch: buffered 36, 72 -> flush, 36, 72 -> flush.
    assert got.counts["spill_flushes"]["objects"] == 2 and got.counts["max_buffered_rows"]["objects"] == 72
    # Map elements come 15 a batch: 15, 30, 45 -> flush, 15 -> flushed at close.
    assert got.counts["spill_flushes"]["map"] == 2 and got.counts["max_buffered_rows"]["map"] == 45
    assert os.path.getsize(got.paths["objects"]) == 12 * Q * D * 4


def test_sites_are_restored_when_the_pass_fails(tmp_path):
    model = FakeVAD()
    before = _site_modules(model)

    def batches():
        yield _inputs(2, 0)
        raise RuntimeError("data loader broke")

    with pytest.raises(RuntimeError, match="data loader broke"):
        collect_queries(model, batches(), SCISConfig(), tmp_path, progress=False)
    assert _site_modules(model) == before


def test_a_site_never_called_is_a_clear_error(tmp_path):
    model = FakeVAD()

    def detection_only(inputs):  # a model that skips the map and planning sites
        O, _ = model.queries(inputs)
        return model.sites.detection_logits(O, model.det_head(O))

    model.forward = detection_only
    with pytest.raises(CollectionError, match="never called site 'map_logits'"):
        collect_queries(model, [_inputs(2, 0)], SCISConfig(), tmp_path, progress=False)
    assert isinstance(model.sites.detection_logits, IdentityLogitSite)


def test_confident_collection_keeps_queries_above_the_thresholds(tmp_path):
    torch.manual_seed(0)
    model = FakeVAD(det_bias=-1.0)
    batches = [_inputs(4, s) for s in range(2)]
    with torch.no_grad():
        O = torch.cat([model.queries(b)[0] for b in batches]).reshape(-1, D)
        Mq = torch.cat([model.queries(b)[1] for b in batches]).reshape(-1, D)
        obj_conf = torch.sigmoid(model.det_head(O)).max(-1).values
        map_conf = torch.sigmoid(model.map_head(Mq)).max(-1).values
        A = model.agent_proj(O)
    # Thresholds inside the spread of the scores, so each set is really filtered.
    t_obj, t_map, t_agent = (float(x) for x in (obj_conf.median(), map_conf.median(), obj_conf.quantile(0.25)))
    cfg = SCISConfig(collect="confident", object_threshold=t_obj, map_threshold=t_map, agent_threshold=t_agent)
    got = collect_queries(model, batches, cfg, tmp_path, progress=False)
    for conf, t in ((obj_conf, t_obj), (map_conf, t_map), (obj_conf, t_agent)):
        assert 0 < int((conf >= t).sum()) < len(conf)
    np.testing.assert_allclose(got.objects, O[obj_conf >= t_obj].numpy(), rtol=1e-6)
    np.testing.assert_allclose(got.map, Mq[map_conf >= t_map].numpy(), rtol=1e-6)
    np.testing.assert_allclose(got.agents, A[obj_conf >= t_agent].numpy(), rtol=1e-6, atol=1e-7)
    assert got.counts["objects_kept"] == int((obj_conf >= t_obj).sum()) and got.counts["objects_seen"] == len(O)


# ---------------------------------------------------------------- build

def test_build_dictionary_end_to_end(tmp_path):
    torch.manual_seed(0)
    model = FakeVAD()
    cfg = SCISConfig(mode="both", k=(4, 3, 2), num_heads=4, seed=3)
    batches = [_inputs(4, s) for s in range(5)]
    d = build_dictionary(model, batches, cfg, tmp_path / "work", checkpoint_hash="deadbeef", progress=False)
    assert d.k == (4, 3, 2) and d.embed_dim == D and d.checkpoint_hash == "deadbeef"
    assert d.algorithm == "kmeans++" and d.seed == 3 and d.collection["collect"] == "all"
    assert d.counts["objects_kept"] == 20 * Q
    assert not any((tmp_path / "work").glob("*.f32"))  # spilled embeddings removed (keep_embeddings=False)
    # The prototypes are centres of the collected queries: each lies inside their bounding box.
    objects = torch.cat([model.queries(b)[0] for b in batches]).reshape(-1, D).detach()
    assert torch.all(d.Z_o >= objects.min(0).values - 1e-5) and torch.all(d.Z_o <= objects.max(0).values + 1e-5)
    # Same data, same seed: the same dictionary.
    again = build_dictionary(model, batches, cfg, tmp_path / "work2", checkpoint_hash="deadbeef", progress=False)
    assert torch.equal(d.Z_o, again.Z_o) and torch.equal(d.Z_a, again.Z_a)
    path = d.save(tmp_path / "dict.safetensors")
    fresh = FakeVAD()
    attach_scis(fresh, ConfounderDictionary.load(path), cfg)
    assert torch.equal(fresh.sites.map_before_planning.dictionary, d.Z_a)
    fresh(batches[0])


def test_matched_collection_keeps_the_queries_matched_to_ground_truth(tmp_path):
    """scis.collect=matched on the real smoke VAD: exactly the queries the Hungarian matcher (last
    layer, the model's loss cost weights) assigns to a box or map element; agents by their object."""
    from sample_factory import make_sample

    from causalvad.engine.run_config import run_preset
    from causalvad.data.batch import collate
    from causalvad.engine.build import build_model
    from causalvad.model.box_code import encode_boxes
    from causalvad.model.losses import map_targets
    from causalvad.model.matching import match_detection, match_map

    torch.manual_seed(0)
    cfg = run_preset("smoke")
    model = build_model(cfg).eval()
    batches = [collate([make_sample(i, n_boxes=2 + i % 3, n_map=1 + i % 2, seed=b) for i in range(3)]) for b in range(2)]
    everything = collect_queries(model, batches, SCISConfig(), tmp_path / "all", progress=False)
    got = collect_queries(model, batches, SCISConfig(collect="matched"), tmp_path / "matched", progress=False)
    loss = cfg.model.loss
    keep_o, keep_m = [], []
    with torch.no_grad():
        for batch in batches:
            out, t = model(batch.inputs), batch.targets
            for i, (labels, orders, valid) in enumerate(map_targets(t)):
                v = t.box_mask[i]
                rows, _ = match_detection(out.det_logits[-1][i], out.det_boxes[-1][i], t.labels[i][v],
                                          encode_boxes(t.boxes[i][v], t.velocities[i][v]), loss.det_match_cls,
                                          loss.det_match_box, loss.focal_alpha, loss.focal_gamma)
                keep_o.append(torch.zeros(out.det_logits.shape[2], dtype=torch.bool).index_fill_(0, rows.long(), True))
                rows, _, _ = match_map(out.map_logits[-1][i], out.map_points[-1][i], labels, orders, valid,
                                       loss.map_match_cls, loss.map_match_pts, loss.focal_alpha, loss.focal_gamma)
                keep_m.append(torch.zeros(out.map_logits.shape[2], dtype=torch.bool).index_fill_(0, rows.long(), True))
    keep_o, keep_m = torch.cat(keep_o).numpy(), torch.cat(keep_m).numpy()
    assert keep_o.sum() == sum(2 + i % 3 for i in range(3)) * 2  # one query per ground-truth box
    assert keep_m.sum() == sum(1 + i % 2 for i in range(3)) * 2  # one per map element
    np.testing.assert_array_equal(got.objects, np.asarray(everything.objects)[keep_o])
    np.testing.assert_array_equal(got.map, np.asarray(everything.map)[keep_m])
    np.testing.assert_array_equal(got.agents, np.asarray(everything.agents)[keep_o])
    assert got.counts["objects_kept"] == int(keep_o.sum()) and got.counts["objects_seen"] == len(keep_o)
    with pytest.raises(CollectionError, match="no targets"):
        collect_queries(model, [b.inputs for b in batches], SCISConfig(collect="matched"), tmp_path / "x", progress=False)
