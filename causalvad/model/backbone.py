"""Image backbones: ResNet-50 (C5 only, VAD-tiny) and a small CNN (nano), written here.

Both map normalised images (N,3,H,W) to one feature map (N,C,H/32,W/32) (the small CNN to
stride 16). ResNet-50 is the torchvision layout (Bottleneck blocks 3-4-6-3, stride on the 3x3
conv) under torchvision's own module names, so an ImageNet state dict in torchvision format
(the file VAD's ``torchvision://resnet50`` names, ``resnet50-0676ba61.pth``) maps onto it key for
key: ``load_resnet50_weights`` (``ModelConfig.backbone_weights``) checks that every key of the
file is used and none of ours is missing. The file's ``fc.weight`` and ``fc.bias`` (the
ImageNet classifier) are unused by design: VAD reads C5, not class scores. ``num_batches_tracked``
(a BatchNorm counter that older torchvision files lack) is taken when present, never required.

BatchNorm is always a real ``nn.BatchNorm2d`` (so a model's state dict is the same whatever its
freezing), and what is frozen depends on whether the backbone starts from ImageNet weights:
  pretrained (``pretrained=True``: ``ModelConfig.backbone_weights`` set) VAD-tiny's recipe:
      ``norm_eval`` (``frozen_bn``): every BatchNorm stays in eval mode under ``model.train()``,
      normalising with the loaded statistics, and its affine terms are not trained (mmcv's
      ``norm_cfg=dict(requires_grad=False), norm_eval=True``); ``frozen_stages`` (1: the stem and
      layer1) are not trained either.
  random (``pretrained=False``): nothing is frozen whatever ``frozen_stages`` and ``frozen_bn``
      say. Freezing the statistics of a randomly initialised BatchNorm (mean 0, variance 1,
      scale 1, shift 0) would make it the identity, and freezing random convolutions freezes
      noise; so a random backbone trains every layer with ordinary batch statistics.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
from torch import nn

# The torchvision ResNet-50 keys this module does not have, by design (the ImageNet classifier).
UNUSED_TORCHVISION_KEYS = ("fc.weight", "fc.bias")
WEIGHTS_HINT = ("torchvision's ImageNet ResNet-50, e.g. https://download.pytorch.org/models/resnet50-0676ba61.pth "
                "(a .pth state dict, or the same keys in a .safetensors file)")


class BackboneWeightsError(ValueError):
    pass


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, in_ch: int, width: int, stride: int):
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = nn.Conv2d(in_ch, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet50(nn.Module):
    """ResNet-50 returning C5 (N,2048,H/32,W/32).

    With ``pretrained`` (ImageNet weights are, or will be, loaded): ``frozen_stages`` 1 freezes
    the stem and layer1 (VAD-tiny), k freezes up to layer k, 0 none; ``frozen_bn`` is VAD's
    ``norm_eval`` (every BatchNorm in eval mode, affine terms not trained). Without
    ``pretrained`` nothing is frozen (module docstring).
    """

    out_channels = 2048

    def __init__(self, frozen_stages: int = 1, frozen_bn: bool = True, pretrained: bool = False):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_ch = 64
        for i, (blocks, width, stride) in enumerate([(3, 64, 1), (4, 128, 2), (6, 256, 2), (3, 512, 2)], start=1):
            layers = []
            for b in range(blocks):
                layers.append(Bottleneck(in_ch, width, stride if b == 0 else 1))
                in_ch = width * Bottleneck.expansion
            self.add_module(f"layer{i}", nn.Sequential(*layers))
        self.pretrained = pretrained
        self.frozen_stages = frozen_stages if pretrained else 0
        self.norm_eval = bool(frozen_bn and pretrained)
        self._freeze()

    def _frozen_modules(self) -> list[nn.Module]:
        mods = [self.conv1, self.bn1] if self.frozen_stages >= 1 else []
        return mods + [getattr(self, f"layer{i}") for i in range(1, self.frozen_stages + 1)]

    def _batch_norms(self) -> list[nn.BatchNorm2d]:
        return [m for m in self.modules() if isinstance(m, nn.BatchNorm2d)]

    def _freeze(self) -> None:
        for m in self._frozen_modules():
            for p in m.parameters():
                p.requires_grad_(False)
        if self.norm_eval:
            for m in self._batch_norms():
                for p in m.parameters():
                    p.requires_grad_(False)

    def train(self, mode: bool = True) -> "ResNet50":
        super().train(mode)
        for m in self._frozen_modules():  # frozen stages keep eval-mode BN statistics
            m.eval()
        if self.norm_eval:  # VAD's norm_eval: the loaded statistics, never batch statistics
            for m in self._batch_norms():
                m.eval()
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def torchvision_key(key: str) -> str:
    """The torchvision ResNet-50 key holding our parameter or buffer ``key``. Our modules carry
    torchvision's names (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer1.0.downsample.0``, ...),
    so the map is the identity; it is one function so that a renamed module shows up here."""
    return key


def read_state_dict(path) -> dict[str, torch.Tensor]:
    """A flat {name: tensor} from ``path`` (.pth/.pt via ``torch.load(weights_only=True)``, which
    runs no code; .safetensors when the safetensors package is installed)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise BackboneWeightsError(f"backbone weights {path} (model.backbone_weights) do not exist; expected {WEIGHTS_HINT}")
    if path.suffix == ".safetensors":
        if importlib.util.find_spec("safetensors") is None:
            raise BackboneWeightsError(f"backbone weights {path}: reading .safetensors needs the safetensors package "
                                       "(pip install safetensors), or give the .pth file")
        from safetensors.torch import load_file  # checked above: only .safetensors weights need it

        try:
            state = load_file(str(path), device="cpu")
        except Exception as e:  # noqa: BLE001 - safetensors raises its own types; name the file
            raise BackboneWeightsError(f"backbone weights {path} are not a readable safetensors file: {e}") from None
    else:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - unpickling errors come in many types; name the file
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            if "weights_only" in str(e) or "weights only" in str(e).lower():
                first = "it holds something other than tensors and plain values, or is not a torch file at all"
            raise BackboneWeightsError(f"backbone weights {path} are corrupt or not a state dict: {first}") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise BackboneWeightsError(f"backbone weights {path} hold a {type(state).__name__} that is not a flat "
                                   f"{{name: tensor}} state dict; expected {WEIGHTS_HINT}")
    return dict(state)


def load_resnet50_weights(model: ResNet50, path) -> None:
    """Copy a torchvision-format ResNet-50 state dict from ``path`` into ``model``.

    Every key of the file is used except ``fc.*`` (unused by design), every parameter and
    BatchNorm statistic of ours is filled; otherwise BackboneWeightsError names the file and the
    missing, unexpected or misshapen keys, and ``model`` is left unchanged."""
    state = read_state_dict(path)
    own = model.state_dict()
    wanted = {torchvision_key(k): k for k in own}
    optional = {k for k in wanted if k.endswith("num_batches_tracked")}
    missing = [k for k in wanted if k not in state and k not in optional]
    unexpected = [k for k in state if k not in wanted and k not in UNUSED_TORCHVISION_KEYS]
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[wanted[k]].shape)}"
              for k in wanted if k in state and state[k].shape != own[wanted[k]].shape]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing: " + ", ".join(missing[:6]) + (" ..." if len(missing) > 6 else ""))
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected: " + ", ".join(unexpected[:6]) + (" ..." if len(unexpected) > 6 else ""))
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:4]) + (" ..." if len(shapes) > 4 else ""))
        raise BackboneWeightsError(f"backbone weights {Path(path).expanduser()} do not fit our ResNet-50 "
                                   f"({'; '.join(parts)}); expected {WEIGHTS_HINT}")
    with torch.no_grad():
        for tv_key, ours in wanted.items():
            if tv_key in state:
                own[ours].copy_(state[tv_key])


class SmallCNN(nn.Module):
    """Four stride-2 3x3 conv blocks (BatchNorm, ReLU): (N,3,H,W) -> (N,8*width,H/16,W/16)."""

    def __init__(self, width: int = 32):
        super().__init__()
        chans = [3, width, 2 * width, 4 * width, 8 * width]
        layers = []
        for c_in, c_out in zip(chans[:-1], chans[1:]):
            layers += [nn.Conv2d(c_in, c_out, 3, 2, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)
        self.out_channels = chans[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def build_backbone(name: str, frozen_stages: int = 1, frozen_bn: bool = True, small_width: int = 32,
                   pretrained: bool = False) -> nn.Module:
    """The named backbone. ``pretrained`` says ImageNet weights will fill it (it loads nothing):
    it turns on the ResNet's freezing (module docstring)."""
    if name == "resnet50":
        return ResNet50(frozen_stages, frozen_bn, pretrained)
    if name == "small_cnn":
        return SmallCNN(small_width)
    raise ValueError(f"unknown backbone {name!r}; expected 'resnet50' or 'small_cnn'")
