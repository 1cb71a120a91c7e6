"""VAD: the assembled planner. Read top to bottom, ``forward`` is the paper's data flow:

  sensors -> [backbone -> neck ->] BEV encoder -> BEV (B,H*W,D)
  BEV -> detection decoder (object queries O) -> site detection_logits(O_last, logits_last)
  BEV -> map decoder (element queries M)      -> site map_logits(M_last, logits_last)
  O' = site objects_before_motion(O), M' = site map_before_motion(M) -> motion decoder -> agents A
  A' = site agents_before_planning(A), M'' = site map_before_planning(M) -> planning decoder -> plan

Logit sites act on the final decoder layer only (Algorithm S.1 / PDM); the logits of the
intermediate layers (used by the auxiliary per-layer losses) stay raw. The map features entering
planning are the decoder's M (not M'): the paper gives planning its own IDM on M.
Positions handed from detection/map to motion and planning are detached (as VAD's reference
points are), so those decoders learn from their own losses only through the queries.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.model.backbone import build_backbone, load_resnet50_weights
from causalvad.model.bev_camera import CameraBEVEncoder, preprocess_images
from causalvad.model.bev_raster import RasterBEVEncoder
from causalvad.model.config import ModelConfig
from causalvad.model.detection import DetectionDecoder
from causalvad.model.losses import vad_loss  # noqa: F401  (re-exported: the engine imports it from here)
from causalvad.model.map_decoder import MapDecoder
from causalvad.model.motion import MotionDecoder
from causalvad.model.neck import FPN1
from causalvad.model.planning import PlanningDecoder
from causalvad.model.predictions import Predictions, decode  # noqa: F401  (re-exported)
from causalvad.model.sites import Sites

log = logging.getLogger(__name__)

STAGES = ("backbone", "neck", "bev_encoder", "detection", "map_decoder", "motion", "planning", "sites")


@dataclass
class VADOutputs:
    """Everything the losses, the decoder of predictions and the SCIS tools read.

    L = decoder layers, Q object queries, M map elements, P=20 points, K=6 modes, T=6 steps.
    det_logits (L,B,Q,10) (layer L-1 after the detection_logits site); det_boxes (L,B,Q,10) box
    code (centre metres); det_queries (B,Q,D) last layer; map_logits (L,B,M,3) (last after the
    map_logits site); map_points (L,B,M,P,2) normalised [0,1]; map_queries (B,M,D) last layer;
    motion_trajs (B,Q,K,T,2) ego-frame positions (m); motion_trajs_rel (B,Q,K,T,2) relative to
    the detected centre; motion_scores (B,Q,K) logits; agent_features (B,Q,D) entering planning
    (after the site); plan_all (B,3,T,2) positions (m); plan (B,T,2) commanded head;
    command (B,); bev (B,H*W,D); ego_query (B,D); ego_agent_attention (B,Q); ego_map_attention (B,M).
    """

    det_logits: torch.Tensor
    det_boxes: torch.Tensor
    det_queries: torch.Tensor
    map_logits: torch.Tensor
    map_points: torch.Tensor
    map_queries: torch.Tensor
    motion_trajs: torch.Tensor
    motion_trajs_rel: torch.Tensor
    motion_scores: torch.Tensor
    agent_features: torch.Tensor
    plan_all: torch.Tensor
    plan: torch.Tensor
    command: torch.Tensor
    bev: torch.Tensor
    ego_query: torch.Tensor
    ego_agent_attention: torch.Tensor
    ego_map_attention: torch.Tensor


def check_inputs(inputs: Inputs, cfg: ModelConfig) -> None:
    """Raise ValueError naming the Inputs field that the config needs and is missing or not finite."""
    needed = ["ego_status", "can_bus", "ego_history", "command"]
    if cfg.bev_encoder == "raster":
        needed.append("raster")
    else:
        needed += ["images", "intrinsics", "cam2ego"]
    for name in needed:
        value = getattr(inputs, name)
        if value is None:
            sensor = "a BEV raster" if name == "raster" else "camera images with intrinsics and cam2ego"
            raise ValueError(f"Inputs.{name} is None, but ModelConfig.bev_encoder={cfg.bev_encoder!r} needs {sensor}")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"Inputs.{name} holds NaN or inf")
    if cfg.bev_encoder == "raster" and (inputs.raster.ndim != 4 or inputs.raster.shape[1] != cfg.raster_channels):
        raise ValueError(f"Inputs.raster has shape {tuple(inputs.raster.shape)}, expected (B,{cfg.raster_channels},H,W)")
    if cfg.bev_encoder == "camera" and (inputs.images.ndim != 5 or inputs.images.shape[2] != 3):
        raise ValueError(f"Inputs.images has shape {tuple(inputs.images.shape)}, expected (B,N,3,H,W)")
    if ((inputs.command < 0) | (inputs.command >= cfg.num_commands)).any():
        raise ValueError(f"Inputs.command holds values outside 0..{cfg.num_commands - 1}")


class VAD(nn.Module):
    """The planner ``cfg`` describes. ``load_backbone_weights``: read ``cfg.backbone_weights``
    (ImageNet ResNet-50) into the backbone now, or, without that file, say once that the ResNet
    starts random. Pass False when a checkpoint's state dict is loaded next: the architecture
    (and its freezing) is the same, the file need not exist, and nothing is said."""

    def __init__(self, cfg: ModelConfig, load_backbone_weights: bool = True):
        super().__init__()
        self.cfg = cfg.validate()
        self.embed_dim = cfg.embed_dim
        if cfg.bev_encoder == "camera":
            pretrained = bool(cfg.backbone_weights)
            self.backbone = build_backbone(cfg.backbone, cfg.frozen_stages, cfg.frozen_bn, cfg.small_cnn_width, pretrained)
            if load_backbone_weights and pretrained:
                load_resnet50_weights(self.backbone, cfg.backbone_weights)
                log.info("backbone: ImageNet ResNet-50 weights from %s (BatchNorm norm_eval=%s, frozen_stages=%d)",
                         cfg.backbone_weights, cfg.frozen_bn, cfg.frozen_stages)
            elif load_backbone_weights and cfg.backbone == "resnet50":
                log.warning("backbone: the ResNet-50 starts from random weights and trains every layer with ordinary "
                            "BatchNorm (VAD-tiny starts from ImageNet: set model.backbone_weights=PATH to torchvision's "
                            "resnet50-0676ba61.pth)")
            self.neck = FPN1(self.backbone.out_channels, cfg.embed_dim)
            self.bev_encoder = CameraBEVEncoder(cfg)
        else:
            self.backbone = None
            self.neck = None
            self.bev_encoder = RasterBEVEncoder(cfg)
        self.detection = DetectionDecoder(cfg)
        self.map_decoder = MapDecoder(cfg)
        self.motion = MotionDecoder(cfg)
        self.planning = PlanningDecoder(cfg)
        self.sites = Sites()
        # The camera encoder attends to the previous BEV, the raster one fuses it when raster_temporal:
        # inference feeds it frame by frame, training through the queue (engine/temporal_queue.py).
        self.temporal = cfg.bev_encoder == "camera" or cfg.raster_temporal

    def encode_bev(self, inputs: Inputs, prev_bev: torch.Tensor | None) -> torch.Tensor:
        """Inputs -> BEV (B,H*W,D). A temporal encoder uses ``prev_bev`` (B,H*W,D) except for the
        samples whose ``inputs.scene_start`` is True, which get exactly the no-previous-BEV result."""
        cfg = self.cfg
        if cfg.bev_encoder == "raster":
            return self.bev_encoder(inputs.raster.float(), inputs.can_bus.float(), prev_bev, inputs.scene_start)
        b, n = inputs.images.shape[:2]
        x, intrinsics = preprocess_images(inputs.images, inputs.intrinsics.float(), (cfg.image_h, cfg.image_w), cfg.image_mean, cfg.image_std, cfg.image_bgr)
        feats = self.neck(self.backbone(x))
        return self.bev_encoder(feats.view(b, n, *feats.shape[1:]), intrinsics, inputs, prev_bev)

    def forward(self, inputs: Inputs, prev_bev: torch.Tensor | None = None) -> VADOutputs:
        cfg = self.cfg
        check_inputs(inputs, cfg)
        if prev_bev is not None and (prev_bev.ndim != 3 or prev_bev.shape[1:] != (cfg.bev_h * cfg.bev_w, cfg.embed_dim)):
            raise ValueError(f"prev_bev has shape {tuple(prev_bev.shape)}, expected (B,{cfg.bev_h * cfg.bev_w},{cfg.embed_dim})")
        bev = self.encode_bev(inputs, prev_bev)
        b = bev.shape[0]
        bev_map = bev.transpose(1, 2).reshape(b, cfg.embed_dim, cfg.bev_h, cfg.bev_w)

        det = self.detection(bev_map)
        det_final = self.sites.detection_logits(det.queries[-1], det.logits[-1])
        det_logits = torch.cat([det.logits[:-1], det_final[None]], 0)

        mp = self.map_decoder(bev_map)
        map_final = self.sites.map_logits(mp.element_queries[-1], mp.logits[-1])
        map_logits = torch.cat([mp.logits[:-1], map_final[None]], 0)

        objects, map_elements = det.queries[-1], mp.element_queries[-1]
        agent_xy = det.reference[..., :2]  # (B,Q,2) normalised, detached
        map_points = mp.points[-1].detach()
        # key selection reads the final (post-site) scores, detached, as VAD's
        agent_scores, map_scores = det_final.detach().sigmoid().max(-1)[0], map_final.detach().sigmoid().max(-1)[0]
        motion = self.motion(self.sites.objects_before_motion(objects), self.sites.map_before_motion(map_elements), agent_xy, map_points, map_scores)

        agents = self.sites.agents_before_planning(motion.agent_features)
        plan = self.planning(agents, agent_xy, self.sites.map_before_planning(map_elements), map_points, inputs.command,
                             inputs.ego_status.float(), agent_scores, map_scores)

        centre = det.boxes[-1][..., :2].detach()
        return VADOutputs(
            det_logits=det_logits, det_boxes=det.boxes, det_queries=objects,
            map_logits=map_logits, map_points=mp.points, map_queries=map_elements,
            motion_trajs=centre[:, :, None, None, :] + motion.trajs_rel, motion_trajs_rel=motion.trajs_rel,
            motion_scores=motion.scores, agent_features=agents,
            plan_all=plan.plan_all, plan=plan.plan, command=inputs.command,
            bev=bev, ego_query=plan.ego_query,
            ego_agent_attention=plan.agent_attention, ego_map_attention=plan.map_attention,
        )


def count_parameters(model: VAD) -> dict[str, int]:
    """Parameters by top-level stage (trainable and frozen together) and the total."""
    out = {}
    for name in STAGES:
        module = getattr(model, name)
        out[name] = 0 if module is None else sum(p.numel() for p in module.parameters())
    out["total"] = sum(p.numel() for p in model.parameters())
    return out
