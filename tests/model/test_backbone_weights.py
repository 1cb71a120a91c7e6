"""ImageNet ResNet-50 weights (``model.backbone_weights``, torchvision key names), VAD's
``norm_eval`` / ``frozen_stages`` with them, real BatchNorm without them, and VAD-tiny's RGB
image normalisation."""

import dataclasses
import logging

import pytest
import torch
from test_model_camera import rig

from causalvad.config import to_dict
from causalvad.engine.run_config import run_preset
from causalvad.engine.checkpoint import load_model_state, save_checkpoint
from causalvad.engine.inference import load_trained
from causalvad.model import VAD, model_preset
from causalvad.model.backbone import (
    UNUSED_TORCHVISION_KEYS,
    BackboneWeightsError,
    ResNet50,
    load_resnet50_weights,
    read_state_dict,
)
from causalvad.model.bev_camera import preprocess_images
from causalvad.model.config import with_changes


def torchvision_resnet50_shapes(with_counters: bool = True) -> dict[str, tuple]:
    """torchvision's ``resnet50().state_dict()`` names and shapes, written out by hand (not read
    from our module), so a renamed or reshaped module of ours fails the tests below."""
    shapes = {"conv1.weight": (64, 3, 7, 7)}

    def bn(prefix, c):
        for s in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{s}"] = (c,)
        if with_counters:
            shapes[f"{prefix}.num_batches_tracked"] = ()

    bn("bn1", 64)
    inplanes = 64
    for i, (blocks, planes) in enumerate([(3, 64), (4, 128), (6, 256), (3, 512)], start=1):
        for b in range(blocks):
            p = f"layer{i}.{b}"
            shapes[f"{p}.conv1.weight"] = (planes, inplanes, 1, 1)
            bn(f"{p}.bn1", planes)
            shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
            bn(f"{p}.bn2", planes)
            shapes[f"{p}.conv3.weight"] = (planes * 4, planes, 1, 1)
            bn(f"{p}.bn3", planes * 4)
            if b == 0:
                shapes[f"{p}.downsample.0.weight"] = (planes * 4, inplanes, 1, 1)
                bn(f"{p}.downsample.1", planes * 4)
            inplanes = planes * 4
    shapes["fc.weight"] = (1000, 2048)
    shapes["fc.bias"] = (1000,)
    return shapes


def value_of(i: int, key: str) -> float:
    """A distinct constant per key (variances positive, conv weights small)."""
    if key.endswith("running_var"):
        return 1.0 + 1e-3 * i
    if key.endswith("num_batches_tracked"):
        return float(i)
    return 1e-3 + 1e-5 * i


def torchvision_state(with_counters: bool = True) -> dict[str, torch.Tensor]:
    # stride-0 constants: the file holds one number per tensor, so it is small and quick
    out = {}
    for i, (k, shape) in enumerate(torchvision_resnet50_shapes(with_counters).items()):
        dtype = torch.long if k.endswith("num_batches_tracked") else torch.float32
        out[k] = torch.tensor(value_of(i, k), dtype=dtype).expand(shape)
    return out


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("imagenet") / "resnet50-0676ba61.pth"
    torch.save(torchvision_state(), path)
    return path


def test_the_hand_written_torchvision_layout_is_resnet50():
    shapes = torchvision_resnet50_shapes()
    assert len(shapes) == 320  # torchvision resnet50().state_dict()
    params = sum(torch.Size(s).numel() for k, s in shapes.items() if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert params == 25_557_032  # torchvision's parameter count


def test_torchvision_state_dict_loads_every_key(weights_file):
    model = ResNet50(pretrained=True)
    load_resnet50_weights(model, weights_file)
    own = model.state_dict()
    names = list(torchvision_resnet50_shapes())
    used = [k for k in names if k not in UNUSED_TORCHVISION_KEYS]
    assert set(used) == set(own)  # every file key but fc.* is ours, none of ours is missing
    for i, k in enumerate(names):
        if k in own:
            assert torch.all(own[k] == value_of(i, k)), k  # each key landed on its own tensor


def test_file_without_batch_counters_loads(tmp_path):
    path = tmp_path / "resnet50-19c8e357.pth"  # older torchvision files carry no num_batches_tracked
    torch.save(torchvision_state(with_counters=False), path)
    model = ResNet50(pretrained=True)
    load_resnet50_weights(model, path)
    assert torch.all(model.layer4[2].bn3.running_var > 1.0)


@pytest.mark.parametrize("change", ["missing", "unexpected", "shape"])
def test_bad_file_names_the_file_and_the_key(tmp_path, change):
    state = torchvision_state()
    if change == "missing":
        del state["layer3.4.bn2.running_var"]
        key = "layer3.4.bn2.running_var"
    elif change == "unexpected":
        state["layer5.0.conv1.weight"] = torch.zeros(1)
        key = "layer5.0.conv1.weight"
    else:
        state["layer2.0.downsample.0.weight"] = torch.zeros(512, 256, 3, 3)
        key = "layer2.0.downsample.0.weight"
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    model = ResNet50(pretrained=True)
    before = model.conv1.weight.clone()
    with pytest.raises(BackboneWeightsError, match=change if change != "shape" else "shape mismatch") as e:
        load_resnet50_weights(model, path)
    assert str(path) in str(e.value) and key in str(e.value)
    assert torch.equal(model.conv1.weight, before)  # nothing half-loaded


def test_unreadable_or_absent_file_is_named(tmp_path):
    with pytest.raises(BackboneWeightsError, match="do not exist") as e:
        read_state_dict(tmp_path / "nowhere.pth")
    assert "nowhere.pth" in str(e.value)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(BackboneWeightsError, match="junk.pth"):
        read_state_dict(junk)
    nested = tmp_path / "nested.pth"
    torch.save({"state_dict": {"conv1.weight": torch.zeros(1)}}, nested)
    with pytest.raises(BackboneWeightsError, match="nested.pth.*flat"):
        read_state_dict(nested)


def test_safetensors_file_is_read(tmp_path):
    pytest.importorskip("safetensors")
    from safetensors.torch import save_file

    path = tmp_path / "resnet50.safetensors"
    save_file({"conv1.weight": torch.ones(64, 3, 7, 7)}, str(path))
    assert torch.equal(read_state_dict(path)["conv1.weight"], torch.ones(64, 3, 7, 7))
    with pytest.raises(BackboneWeightsError, match="resnet50.safetensors.*missing: bn1.weight"):
        load_resnet50_weights(ResNet50(pretrained=True), path)


def _bn_stats(model):
    return [m.running_mean.clone() for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]


def test_norm_eval_with_weights_keeps_loaded_statistics(weights_file):
    model = ResNet50(frozen_stages=1, frozen_bn=True, pretrained=True)
    load_resnet50_weights(model, weights_file)
    model.train()
    assert all(not m.training for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = _bn_stats(model)
    out = model(torch.randn(2, 3, 64, 64))
    assert out.shape == (2, 2048, 2, 2) and torch.isfinite(out).all()
    assert all(torch.equal(a, b) for a, b in zip(before, _bn_stats(model)))
    named = dict(model.named_parameters())
    assert not any(p.requires_grad for n, p in named.items() if ".bn" in n or "downsample.1" in n or n.startswith("bn1"))
    assert not any(p.requires_grad for n, p in named.items() if n.startswith(("conv1", "layer1.")))  # frozen_stages=1
    later = [p for n, p in named.items() if n.startswith(("layer2.", "layer3.", "layer4.")) and ".conv" in n]
    assert later and all(p.requires_grad for p in later)


def test_random_backbone_trains_real_batchnorm():
    model = ResNet50(frozen_stages=1, frozen_bn=True, pretrained=False).train()  # the flags need weights
    before = _bn_stats(model)
    model(torch.randn(2, 3, 64, 64) + 3.0)
    after = _bn_stats(model)
    assert all(not torch.equal(a, b) for a, b in zip(before, after))  # every BN, stem and layer1 included
    assert all(p.requires_grad for p in model.parameters())


def _camera_resnet(weights=""):
    return with_changes(model_preset("smoke"), bev_encoder="camera", backbone="resnet50",
                        image_h=64, image_w=64, backbone_weights=str(weights))


def test_vad_build_loads_the_weights_and_logs_a_random_backbone(weights_file, caplog):
    with caplog.at_level(logging.INFO, logger="causalvad.model.vad"):
        model = VAD(_camera_resnet(weights_file))
    assert torch.all(model.backbone.layer4[2].bn3.running_var > 1.0)  # from the file
    assert not any("random" in r.message for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="causalvad.model.vad"):
        VAD(_camera_resnet())
    random_lines = [r for r in caplog.records if "random" in r.message]
    assert len(random_lines) == 1 and random_lines[0].levelno == logging.WARNING
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="causalvad.model.vad"):
        VAD(_camera_resnet(), load_backbone_weights=False)  # a checkpoint follows: nothing to say
    assert not caplog.records


def test_backbone_weights_only_for_the_camera_resnet():
    with pytest.raises(ValueError, match="backbone_weights"):
        with_changes(model_preset("smoke"), backbone_weights="w.pth")  # raster encoder
    with pytest.raises(ValueError, match="backbone_weights"):
        with_changes(model_preset("smoke"), bev_encoder="camera", backbone_weights="w.pth")  # small CNN


def test_cli_override_sets_the_path():
    cfg = run_preset("tiny", ["model.backbone_weights=/data/resnet50-0676ba61.pth"])
    assert cfg.model.backbone_weights == "/data/resnet50-0676ba61.pth"


def test_checkpoint_overrides_the_weights_and_loads_without_the_file(tmp_path, weights_file):
    gone = tmp_path / "resnet50-0676ba61.pth"
    gone.write_bytes(weights_file.read_bytes())
    cfg = run_preset("smoke")
    cfg = dataclasses.replace(cfg, model=_camera_resnet(gone))
    trained = VAD(cfg.model)
    with torch.no_grad():
        trained.backbone.layer2[0].conv1.weight.fill_(0.25)  # "trained" away from ImageNet
    save_checkpoint(tmp_path / "model.pt", {"model": trained.state_dict(), "step": 1, "epoch": 0, "config": to_dict(cfg)})
    gone.unlink()  # evaluating on a machine without the ImageNet file
    model, loaded_cfg, _ = load_trained(tmp_path / "model.pt")
    assert loaded_cfg.model.backbone_weights == str(gone)
    assert torch.all(model.backbone.layer2[0].conv1.weight == 0.25)
    assert model.backbone.norm_eval and not model.backbone.conv1.weight.requires_grad  # same recipe
    # and a fresh build from the file, then a checkpoint load, ends with the checkpoint's values
    fresh = VAD(_camera_resnet(weights_file))
    load_model_state(fresh, trained.state_dict(), "trained")
    assert torch.all(fresh.backbone.layer2[0].conv1.weight == 0.25)


def test_tiny_normalises_rgb_as_vad_tiny():
    cfg = model_preset("tiny")
    assert not cfg.image_bgr
    assert cfg.image_mean == (123.675, 116.28, 103.53) and cfg.image_std == (58.395, 57.12, 57.375)
    k, _ = rig()
    pixel = torch.tensor([255, 0, 128], dtype=torch.uint8).view(1, 1, 3, 1, 1).expand(1, 1, 3, 2, 2)
    x, _ = preprocess_images(pixel, k[:, :1], (2, 2), cfg.image_mean, cfg.image_std, cfg.image_bgr)
    expected = torch.tensor([(255 - 123.675) / 58.395, (0 - 116.28) / 57.12, (128 - 103.53) / 57.375])
    assert torch.allclose(x[0, :, 0, 0], expected)
