"""SparseDrive and SparseDrive-I (causalvad/model/sparse/): shapes of the VAD output contract, a
forward/backward on smoke per variant with and without SCIS (attach_scis with a placeholder
dictionary, as build_model does), the sites, the temporal state and the ego-status switch."""

import pytest
import torch

from causalvad.engine.run_config import run_preset
from causalvad.data.batch import collate
from causalvad.engine.build import build_model, loss_function
from causalvad.model import decode
from causalvad.model.sites import SITE_NAMES
from causalvad.model.sparse import SparseDrive, SparseOutputs
from causalvad.model.toy_samples import toy_batch, toy_sample
from causalvad.scis.config import SCISConfig

VARIANTS = {
    "sparsedrive-raster": [],
    "sparsedrive-i-raster": ["model.sparse.plan_stages=3"],
    "sparsedrive-camera": ["model.bev_encoder=camera"],
    "sparsedrive-i-camera": ["model.bev_encoder=camera", "model.sparse.plan_stages=2"],
}


def smoke_batch(cfg, n=2):
    images = (cfg.model.image_h, cfg.model.image_w) if cfg.model.bev_encoder == "camera" else None
    return toy_batch(n, images=images)


def check_contract(cfg, out: SparseOutputs, b: int) -> None:
    m = cfg.model
    L, Ld, Q, M, D = m.det_layers, m.map_layers, m.num_object_queries, m.num_map_queries, m.embed_dim
    S, Ke = m.sparse.plan_stages, m.sparse.plan_modes
    expected = {
        "det_logits": (L, b, Q, 10), "det_boxes": (L, b, Q, 10), "det_queries": (b, Q, D),
        "map_logits": (Ld, b, M, 3), "map_points": (Ld, b, M, 20, 2), "map_queries": (b, M, D),
        "motion_trajs": (b, Q, 6, 6, 2), "motion_trajs_rel": (b, Q, 6, 6, 2), "motion_scores": (b, Q, 6),
        "agent_features": (b, Q, D), "plan_all": (b, 3, 6, 2), "plan": (b, 6, 2), "command": (b,),
        "ego_query": (b, D), "ego_agent_attention": (b, Q), "ego_map_attention": (b, M),
        "plan_modes": (S, b, 3, Ke, 6, 2), "plan_mode_scores": (S, b, 3, Ke), "ego_status_pred": (b, 5),
    }
    for name, shape in expected.items():
        assert tuple(getattr(out, name).shape) == shape, name
    assert out.bev.shape[0] == b and out.bev.ndim == 3  # the packed instance bank
    assert torch.all((out.map_points >= 0) & (out.map_points <= 1))
    for i in range(b):
        assert torch.equal(out.plan[i], out.plan_all[i, out.command[i]])
        # hierarchical selection: each command's plan is one of its own candidates
        for c in range(3):
            assert any(torch.equal(out.plan_all[i, c], cand) for cand in out.plan_modes[-1, i, c])


@pytest.mark.parametrize("scis", ["none", "both"])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_forward_backward_on_smoke(variant, scis):
    torch.manual_seed(0)
    cfg = run_preset("sparse-smoke", VARIANTS[variant] + ["model.image_h=32", "model.image_w=64", f"scis.mode={scis}"])
    model = build_model(cfg)
    assert isinstance(model, SparseDrive) and model.temporal
    batch = smoke_batch(cfg)
    out = model(batch.inputs)
    check_contract(cfg, out, 2)
    # second frame: the bank carried for sample 0, a scene start for sample 1
    out = model(batch.inputs.replace(scene_start=torch.tensor([False, True])), prev_bev=out.bev)
    check_contract(cfg, out, 2)
    terms = loss_function(cfg)(out, batch.targets)
    assert all(torch.isfinite(v) for v in terms.values())
    terms["total"].backward()
    grads = {n: p.grad for n, p in model.named_parameters() if p.requires_grad}
    assert all(g is None or torch.isfinite(g).all() for g in grads.values())
    for stage in ("detection", "map_decoder", "motion_planner"):
        assert any(g is not None and g.abs().sum() > 0 for n, g in grads.items() if n.startswith(stage + ".")), stage
    if scis == "both":
        for site in SITE_NAMES:  # every SCIS module learns
            assert any(g is not None and g.abs().sum() > 0 for n, g in grads.items() if n.startswith(f"sites.{site}.")), site
    pred = decode(out)
    assert pred.plan.shape == (2, 6, 2) and pred.det_boxes.shape == (2, cfg.model.num_object_queries, 7)


@pytest.mark.parametrize("stages", [1, 3])
def test_every_site_is_called_with_the_queries_it_names(stages):
    cfg = run_preset("sparse-smoke", [f"model.sparse.plan_stages={stages}"])
    model = build_model(cfg)
    seen = {}

    class Record(torch.nn.Module):
        def __init__(self, name, logit):
            super().__init__()
            self.name, self.logit = name, logit

        def forward(self, queries, logits=None):
            seen.setdefault(self.name, []).append(tuple(queries.shape))
            return logits if self.logit else queries

    for name in SITE_NAMES:
        model.sites.set(name, Record(name, name.endswith("_logits")))
    model(smoke_batch(cfg).inputs)
    m = cfg.model
    Q, M, D = m.num_object_queries, m.num_map_queries, m.embed_dim
    assert seen["detection_logits"] == [(2, Q, D)] and seen["map_logits"] == [(2, M, D)]
    assert seen["objects_before_motion"] == [(2, Q, D)]
    assert seen["map_before_motion"] == [(2, M, D)] and seen["map_before_planning"] == [(2, M, D)]
    # A' once per joint layer, then once per SparseDrive-I stage
    assert seen["agents_before_planning"] == [(2, Q, D)] * (m.sparse.motion_layers + stages - 1)


def test_scene_start_ignores_the_previous_state_and_a_carried_frame_uses_it():
    torch.manual_seed(0)
    cfg = run_preset("sparse-smoke")
    model = build_model(cfg).eval()
    inputs = smoke_batch(cfg).inputs
    with torch.no_grad():
        first = model(inputs)
        fresh = model(inputs)
        again = model(inputs.replace(scene_start=torch.tensor([False, True])), prev_bev=first.bev)
    assert torch.allclose(again.plan[1], fresh.plan[1], atol=1e-5)
    assert torch.allclose(again.det_boxes[:, 1], fresh.det_boxes[:, 1], atol=1e-5)
    assert not torch.allclose(again.det_boxes[:, 0], fresh.det_boxes[:, 0])
    with pytest.raises(ValueError, match="prev_bev"):
        model(inputs, prev_bev=first.bev[:, :-1])


@pytest.mark.parametrize("mode,reads_can_bus", [("none", False), ("can_bus", True), ("can_bus_planner", True)])
def test_ego_status_switch(mode, reads_can_bus):
    torch.manual_seed(0)
    cfg = run_preset("sparse-smoke", [f"model.ego_status={mode}"])
    model = build_model(cfg).eval()
    inputs = smoke_batch(cfg).inputs
    other = inputs.replace(can_bus=inputs.can_bus + 3.0, ego_status=inputs.ego_status + 3.0)
    with torch.no_grad():
        a, b = model(inputs), model(other)
    assert torch.allclose(a.ego_status_target + 3.0, b.ego_status_target)
    changed = not torch.allclose(a.plan_modes, b.plan_modes, atol=1e-6)
    assert changed == reads_can_bus
    assert torch.allclose(a.det_logits, b.det_logits, atol=1e-6)  # perception never reads the CAN bus


def test_dictionary_collector_reads_the_sparse_sites(tmp_path):
    from causalvad.scis.collect import collect_queries

    cfg = run_preset("sparse-smoke")
    model = build_model(cfg)
    batches = [collate([toy_sample(i) for i in range(2)])]
    got = collect_queries(model, batches, SCISConfig(collect="all"), tmp_path, progress=False)
    m = cfg.model
    assert got.objects.shape == (2 * m.num_object_queries, m.embed_dim)
    assert got.map.shape == (2 * m.num_map_queries, m.embed_dim)
    assert got.agents.shape == (2 * m.num_object_queries, m.embed_dim)


def test_presets_and_arch_switch():
    for size in ("smoke", "nano", "tiny"):
        cfg = run_preset(f"sparse-{size}")
        vad = run_preset(size)
        assert cfg.model.arch == "sparsedrive" and cfg.model.ego_status == "none"
        assert cfg.train == vad.train  # the schedule of the VAD preset of its size
        assert cfg.model.num_object_queries == vad.model.num_object_queries
    assert run_preset("nano", ["model.arch=sparsedrive"]).model.arch == "sparsedrive"
    with pytest.raises(ValueError, match="arch"):
        run_preset("nano", ["model.arch=uniad"]).model.validate()
    with pytest.raises(ValueError, match="temporal_det"):
        run_preset("sparse-smoke", ["model.sparse.temporal_det=16"]).model.validate()
