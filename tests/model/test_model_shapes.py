"""Shapes of every stage for the presets, the intervention sites, the ego-status switch and
the input checks."""

import dataclasses
import math

import pytest
import torch
from test_model_camera import rig
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.model import VAD, decode, model_preset, vad_loss
from causalvad.model.config import with_changes
from causalvad.model.vad import count_parameters


def make_inputs(cfg, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    inputs = Inputs(
        ego_status=torch.randn(b, 5, generator=g), can_bus=torch.randn(b, 18, generator=g),
        ego_history=torch.randn(b, 4, 2, generator=g), command=torch.arange(b) % 3,
        ego_pose=torch.zeros(b, 3, dtype=torch.float64), scene_start=torch.ones(b, dtype=torch.bool),
    )
    if cfg.bev_encoder == "raster":
        inputs.raster = torch.rand(b, 3, 100, 100, generator=g)
    else:
        k, c2e = rig()  # intrinsics for 32x64 images
        inputs.images = torch.randint(0, 255, (b, 6, 3, 32, 64), dtype=torch.uint8, generator=g)
        inputs.intrinsics = k.expand(b, -1, -1, -1).clone()
        inputs.cam2ego = c2e.expand(b, -1, -1, -1).clone()
    return inputs


def check_output_shapes(cfg, out, b):
    L, Ld, Q, M, D = cfg.det_layers, cfg.map_layers, cfg.num_object_queries, cfg.num_map_queries, cfg.embed_dim
    expected = {
        "det_logits": (L, b, Q, 10), "det_boxes": (L, b, Q, 10), "det_queries": (b, Q, D),
        "map_logits": (Ld, b, M, 3), "map_points": (Ld, b, M, 20, 2), "map_queries": (b, M, D),
        "motion_trajs": (b, Q, 6, 6, 2), "motion_trajs_rel": (b, Q, 6, 6, 2), "motion_scores": (b, Q, 6),
        "agent_features": (b, Q, D), "plan_all": (b, 3, 6, 2), "plan": (b, 6, 2), "command": (b,),
        "bev": (b, cfg.bev_h * cfg.bev_w, D), "ego_query": (b, D),
        "ego_agent_attention": (b, Q), "ego_map_attention": (b, M),
    }
    for name, shape in expected.items():
        assert tuple(getattr(out, name).shape) == shape, name
    assert torch.all((out.map_points >= 0) & (out.map_points <= 1))
    for i in range(b):
        assert torch.equal(out.plan[i], out.plan_all[i, out.command[i]])


@pytest.mark.parametrize("preset,encoder", [("smoke", "raster"), ("smoke", "camera"), ("nano", "raster"), ("nano", "camera")])
def test_stage_shapes(preset, encoder):
    torch.manual_seed(0)
    cfg = with_changes(model_preset(preset), bev_encoder=encoder, image_h=32, image_w=64)
    model = VAD(cfg)
    b = 2
    out = model(make_inputs(cfg, b))
    check_output_shapes(cfg, out, b)
    assert model.embed_dim == cfg.embed_dim
    for stage in ("backbone", "neck", "bev_encoder", "detection", "map_decoder", "motion", "planning", "sites"):
        assert hasattr(model, stage)
    assert (model.backbone is None) == (encoder == "raster")
    # the camera model is temporal: a previous BEV is accepted and changes the result
    if encoder == "camera":
        inputs = make_inputs(cfg, b)
        inputs.scene_start = torch.tensor([False, True])
        model.eval()
        with torch.no_grad():
            first = model(inputs)
            again = model(inputs, prev_bev=first.bev + 1.0)
        assert not torch.allclose(again.bev[0], first.bev[0])
        assert torch.allclose(again.bev[1], first.bev[1], atol=1e-5)  # scene start: previous BEV unused
    pred = decode(out, score_threshold=0.3)
    Q, M = cfg.num_object_queries, cfg.num_map_queries
    assert pred.det_boxes.shape == (b, Q, 7) and pred.det_velocities.shape == (b, Q, 2)
    assert pred.det_scores.shape == (b, Q) and pred.det_labels.shape == (b, Q)
    assert pred.map_polylines.shape == (b, M, 20, 2) and pred.map_labels.shape == (b, M)
    assert pred.motion_trajs.shape == (b, Q, 6, 6, 2) and pred.plan.shape == (b, 6, 2)
    assert torch.all(pred.map_polylines[..., 0].abs() <= 15.0 + 1e-4)


def test_decode_recovers_boxes_from_the_code():
    cfg = model_preset("smoke")
    out = VAD(cfg)(make_inputs(cfg, 1))
    code = torch.zeros_like(out.det_boxes)
    code[-1, 0, 0] = torch.tensor([1.0, 2.0, math.log(2.0), math.log(4.5), 0.3, math.log(1.6), 1.0, 0.0, 3.0, -1.0])
    out = dataclasses.replace(out, det_boxes=code)
    pred = decode(out)
    assert torch.allclose(pred.det_boxes[0, 0], torch.tensor([1.0, 2.0, 0.3, 2.0, 4.5, 1.6, math.pi / 2]), atol=1e-5)
    assert torch.allclose(pred.det_velocities[0, 0], torch.tensor([3.0, -1.0]))


class Recorder(nn.Module):
    def __init__(self, log, name, logit=False, add=0.0):
        super().__init__()
        self.log, self.name, self.logit, self.add = log, name, logit, add

    def forward(self, queries, logits=None):
        self.log[self.name] = tuple(queries.shape) if logits is None else (tuple(queries.shape), tuple(logits.shape))
        return (logits if self.logit else queries) + self.add


def test_sites_are_called_as_algorithm_s1():
    torch.manual_seed(0)
    cfg = model_preset("smoke")
    model = VAD(cfg).eval()
    inputs = make_inputs(cfg, 2)
    with torch.no_grad():
        base = model(inputs)
    log = {}
    model.sites.set("detection_logits", Recorder(log, "detection_logits", logit=True, add=1.0))
    model.sites.set("map_logits", Recorder(log, "map_logits", logit=True, add=2.0))
    for name in ("objects_before_motion", "map_before_motion", "agents_before_planning", "map_before_planning"):
        model.sites.set(name, Recorder(log, name))
    with torch.no_grad():
        out = model(inputs)
    Q, M, D = cfg.num_object_queries, cfg.num_map_queries, cfg.embed_dim
    assert torch.allclose(out.ego_agent_attention.sum(-1), torch.ones(2), atol=1e-5)
    assert torch.allclose(out.ego_map_attention.sum(-1), torch.ones(2), atol=1e-5)
    assert log["detection_logits"] == ((2, Q, D), (2, Q, 10))
    assert log["map_logits"] == ((2, M, D), (2, M, 3))
    for name in ("objects_before_motion", "agents_before_planning"):
        assert log[name] == (2, Q, D)
    for name in ("map_before_motion", "map_before_planning"):
        assert log[name] == (2, M, D)
    # logit sites act on the final layer only; intermediate layers stay raw
    assert torch.allclose(out.det_logits[-1], base.det_logits[-1] + 1.0, atol=1e-5)
    assert torch.allclose(out.det_logits[:-1], base.det_logits[:-1])
    assert torch.allclose(out.map_logits[-1], base.map_logits[-1] + 2.0, atol=1e-5)
    assert torch.allclose(out.map_logits[:-1], base.map_logits[:-1])
    # a query site changes what planning reads
    model.sites.set("agents_before_planning", Recorder(log, "agents_before_planning", add=5.0))
    with torch.no_grad():
        shifted = model(inputs)
    assert not torch.allclose(shifted.plan, out.plan)


@pytest.mark.parametrize("mode", ["none", "can_bus", "can_bus_planner"])
def test_ego_status_switch(mode):
    torch.manual_seed(0)
    cfg = with_changes(model_preset("smoke"), ego_status=mode)
    model = VAD(cfg).eval()
    inputs = make_inputs(cfg, 2)
    with torch.no_grad():
        base = model(inputs).plan
        other_can = model(inputs.replace(can_bus=inputs.can_bus + 3.0)).plan
        other_status = model(inputs.replace(ego_status=inputs.ego_status + 3.0)).plan
    assert (model.bev_encoder.can_bus_mlp is None) == (mode == "none")
    assert torch.allclose(base, other_can) == (mode == "none")
    assert torch.allclose(base, other_status) == (mode != "can_bus_planner")


def test_missing_sensor_and_nan_are_named():
    cfg = model_preset("smoke")
    model = VAD(cfg)
    inputs = make_inputs(cfg, 1)
    with pytest.raises(ValueError, match="Inputs.raster"):
        model(inputs.replace(raster=None))
    bad = inputs.raster.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="Inputs.raster holds NaN"):
        model(inputs.replace(raster=bad))
    with pytest.raises(ValueError, match="Inputs.can_bus holds NaN"):
        model(inputs.replace(can_bus=torch.full((1, 18), float("nan"))))
    camera = VAD(with_changes(cfg, bev_encoder="camera"))
    with pytest.raises(ValueError, match="Inputs.images"):
        camera(inputs)


def test_presets_and_unknown_preset():
    with pytest.raises(ValueError, match="smoke, nano, tiny"):
        model_preset("huge")
    with pytest.raises(ValueError, match="ego_status"):
        with_changes(model_preset("smoke"), ego_status="planner")
    tiny = model_preset("tiny")
    assert (tiny.image_w, tiny.image_h, tiny.embed_dim, tiny.ffn_dim, tiny.bev_h, tiny.bev_w) == (640, 384, 256, 512, 100, 100)
    assert (tiny.num_object_queries, tiny.num_map_queries, tiny.map_points, tiny.bev_layers) == (300, 100, 20, 3)
    assert (tiny.backbone, tiny.bev_encoder, tiny.ego_status) == ("resnet50", "camera", "can_bus")
    assert model_preset("nano").bev_encoder == "raster"


def test_tiny_parameters_by_stage():
    counts = count_parameters(VAD(model_preset("tiny")))
    # ResNet-50 without its classifier: 23.5 M (torchvision's 25.6 M less the 2.05 M fc layer)
    assert counts["backbone"] == 25_557_032 - (2048 * 1000 + 1000)  # torchvision resnet50 less fc
    assert counts["neck"] == 2048 * 256 + 256 + 256 * 256 * 9 + 256
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")


def test_frozen_backbone_stages():
    # VAD's freezing applies to an ImageNet backbone (backbone_weights set; the file is not read
    # here, as when a checkpoint follows); a random one trains everything (test_backbone_weights.py)
    cfg = with_changes(model_preset("smoke"), bev_encoder="camera", backbone="resnet50", image_h=64, image_w=64,
                       backbone_weights="resnet50-0676ba61.pth")
    model = VAD(cfg, load_backbone_weights=False)
    frozen = [n for n, p in model.backbone.named_parameters() if not p.requires_grad]
    assert any(n.startswith("conv1") for n in frozen) and any(n.startswith("layer1.") for n in frozen)
    later = [p for n, p in model.backbone.named_parameters() if n.startswith(("layer2.", "layer3.", "layer4.")) and ".conv" in n]
    assert later and all(p.requires_grad for p in later)
    bn = [p for n, p in model.backbone.named_parameters() if ".bn" in n]
    assert bn and not any(p.requires_grad for p in bn)  # frozen BN everywhere (VAD)


def test_vad_loss_terms_and_weights():
    from causalvad.model.toy_samples import toy_batch

    torch.manual_seed(0)
    cfg = model_preset("smoke")
    model = VAD(cfg).eval()
    batch = toy_batch(2)
    with torch.no_grad():
        out = model(batch.inputs)
    terms = vad_loss(out, batch.targets, cfg.loss)
    names = {"det_cls", "det_box", "map_cls", "map_pts", "map_dir", "motion_reg", "motion_cls",
             "plan_imitation", "plan_boundary", "plan_collision", "plan_lane_dir", "total"}
    assert set(terms) == names
    assert math.isclose(terms["total"].item(), sum(v.item() for k, v in terms.items() if k != "total"), rel_tol=1e-5)
    doubled = vad_loss(out, batch.targets, dataclasses.replace(cfg.loss, det_box=0.5, plan_imitation=2.0))
    assert math.isclose(doubled["det_box"].item(), 2 * terms["det_box"].item(), rel_tol=1e-5)
    assert math.isclose(doubled["plan_imitation"].item(), 2 * terms["plan_imitation"].item(), rel_tol=1e-5)


@pytest.mark.slow
def test_tiny_forward_shapes():
    torch.manual_seed(0)
    cfg = model_preset("tiny")
    model = VAD(cfg).eval()
    with torch.no_grad():
        out = model(make_inputs(cfg, 1))  # 32x64 images, resized to 640x384 with their intrinsics
    check_output_shapes(cfg, out, 1)


def test_raster_encoder_head_is_its_1x1_conv():
    """The head's 1x1 conv runs as a linear map over the cells; the result is the conv's."""
    from causalvad.model.bev_raster import RasterBEVEncoder

    torch.manual_seed(0)
    encoder = RasterBEVEncoder(model_preset("nano")).eval()
    raster, can_bus = torch.rand(2, 3, 100, 100), torch.randn(2, 18)
    with torch.no_grad():
        x = encoder.body(raster)
        conv = encoder.head(x).flatten(2).transpose(1, 2) + encoder.pos()[None] + encoder.can_bus_mlp(can_bus)[:, None, :]
        assert torch.allclose(encoder(raster, can_bus), encoder.norm(conv), atol=1e-6)
