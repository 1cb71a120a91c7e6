"""SparseDrive (and SparseDrive-I) on VAD's contract. Read top to bottom, ``forward`` is:

  sensors -> [backbone -> neck] image features (B,6,D,h,w)  |  raster CNN -> feature map (B,1,D,H,W)
  previous frame's bank (prev_bev) -> ego-motion compensated carried instances
  detection instances O -> site detection_logits(O_last, logits_last)
  map instances M       -> site map_logits(M_last, logits_last)
  O' = site objects_before_motion(O), M' = site map_before_motion(M), M'' = site map_before_planning(M)
  parallel motion planner over [O'; ego] (A' = site agents_before_planning(A) in every layer)
  [SparseDrive-I: N-1 planning stages, A'_s = site agents_before_planning(A + motion)]
  hierarchical selection -> plan_all (B,3,T,2), plan (B,T,2)
  the bank for the next frame -> outputs.bev (packed, instance_bank.py)

The outputs are ``VADOutputs`` (plus the planning candidates and the ego status), so ``vad_loss``,
``decode``, the engine, the metrics, the dictionary collector and ``attach_scis`` read them as
they read VAD's. ``bev`` holds the packed instance bank instead of a BEV: the engine's temporal
queue and inference hand it back as ``prev_bev`` (``temporal`` is True). ``det_boxes`` are the
refined anchors (box codes), ``map_points`` the refined polylines (normalised, 20 points).
As in VAD, positions handed to the motion planner are detached.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.geometry import CAMERAS
from causalvad.model.backbone import build_backbone, load_resnet50_weights
from causalvad.model.bev_camera import preprocess_images
from causalvad.model.bev_raster import RasterBEVEncoder
from causalvad.model.config import ModelConfig, with_changes
from causalvad.model.neck import FPN1
from causalvad.model.sites import Sites
from causalvad.model.sparse.deformable_aggregation import ego_to_camera, project_to_cameras, project_to_raster
from causalvad.model.sparse.instance_bank import BankState, EgoMotion, StateLayout, carried_confidence, gather_rows, topk_rows
from causalvad.model.sparse.iterative import IterativePlanner
from causalvad.model.sparse.motion_planner import MotionPlanner
from causalvad.model.sparse.perception import SparseDetectionHead, SparseMapHead
from causalvad.model.sparse.selection import hierarchical_select
from causalvad.model.vad import VADOutputs, check_inputs

log = logging.getLogger(__name__)

STAGES = ("backbone", "neck", "raster_encoder", "detection", "map_decoder", "motion_planner", "planning_stages", "sites")


@dataclass
class SparseOutputs(VADOutputs):
    """VADOutputs, and: plan_modes (S,B,3,Ke,T,2) every stage's candidates (m); plan_mode_scores
    (S,B,3,Ke) logits; ego_status_pred (B,5) predicted from the ego feature; ego_status_target (B,5)
    the measured status, carried for the auxiliary loss only (no layer reads it, whatever ego_status)."""

    plan_modes: torch.Tensor
    plan_mode_scores: torch.Tensor
    ego_status_pred: torch.Tensor
    ego_status_target: torch.Tensor


class SparseDrive(nn.Module):
    """``cfg.arch == "sparsedrive"``; ``load_backbone_weights`` as for ``VAD``."""

    def __init__(self, cfg: ModelConfig, load_backbone_weights: bool = True):
        super().__init__()
        self.cfg = cfg.validate()
        if cfg.arch != "sparsedrive":
            raise ValueError(f"SparseDrive needs ModelConfig.arch='sparsedrive', got {cfg.arch!r}")
        self.embed_dim = cfg.embed_dim
        sp = cfg.sparse
        self.backbone = self.neck = self.raster_encoder = None
        if cfg.bev_encoder == "camera":
            pretrained = bool(cfg.backbone_weights)
            self.backbone = build_backbone(cfg.backbone, cfg.frozen_stages, cfg.frozen_bn, cfg.small_cnn_width, pretrained)
            if load_backbone_weights and pretrained:
                load_resnet50_weights(self.backbone, cfg.backbone_weights)
            self.neck = FPN1(self.backbone.out_channels, cfg.embed_dim)
            views = len(CAMERAS)
        else:
            # the raster's CNN as VAD-nano's, with nothing of the CAN bus in it: a feature map, not a query grid
            self.raster_encoder = RasterBEVEncoder(with_changes(cfg, ego_status="none", raster_temporal=False))
            views = 1
        self.detection = SparseDetectionHead(cfg, views)
        self.map_decoder = SparseMapHead(cfg, views)
        self.motion_planner = MotionPlanner(cfg)
        self.planning_stages = IterativePlanner(cfg) if sp.plan_stages > 1 else None
        self.sites = Sites()
        self.layout = StateLayout(cfg.embed_dim, sp.temporal_det, sp.temporal_map, cfg.map_points, sp.queue_length)
        self.temporal = True  # the bank: the engine's queue and inference hand outputs.bev back as prev_bev

    def features(self, inputs: Inputs):
        """-> features (B,V,D,h,w) and ``project`` (keypoints (B,N,K,3) m -> uv (B,V,N,K,2), visible)."""
        cfg = self.cfg
        if cfg.bev_encoder == "raster":
            fmap = self.raster_encoder(inputs.raster.float(), inputs.can_bus.float())  # (B,H*W,D)
            b = fmap.shape[0]
            return fmap.transpose(1, 2).reshape(b, 1, cfg.embed_dim, cfg.bev_h, cfg.bev_w), project_to_raster
        b, n = inputs.images.shape[:2]
        x, intrinsics = preprocess_images(inputs.images, inputs.intrinsics.float(), (cfg.image_h, cfg.image_w), cfg.image_mean, cfg.image_std, cfg.image_bgr)
        feats = self.neck(self.backbone(x))
        ego2cam = ego_to_camera(inputs.cam2ego.float())
        return feats.view(b, n, *feats.shape[1:]), lambda kp: project_to_cameras(kp, intrinsics, ego2cam, (cfg.image_h, cfg.image_w))

    def encode_bev(self, inputs: Inputs, prev_bev: torch.Tensor | None) -> torch.Tensor:
        """The temporal queue's history pass: the bank this frame hands on (B,R,F). A sparse model
        has no BEV to stop at, so this is the whole forward (the queue runs it without gradient)."""
        return self.forward(inputs, prev_bev).bev

    def forward(self, inputs: Inputs, prev_bev: torch.Tensor | None = None) -> SparseOutputs:
        cfg, sp = self.cfg, self.cfg.sparse
        check_inputs(inputs, cfg)
        prev = self.layout.unpack(prev_bev) if prev_bev is not None else None
        features, project = self.features(inputs)
        b, q = features.shape[0], cfg.num_object_queries
        has_prev = ~inputs.scene_start.bool() if prev is not None else torch.zeros(b, dtype=torch.bool, device=features.device)
        carried_det = carried_map = None
        if prev is not None:
            motion = EgoMotion.from_can_bus(inputs.can_bus)
            carried_det = (prev.det_feat, motion.boxes(prev.det_anchor))
            carried_map = (prev.map_feat, motion.map_points(prev.map_points))

        det = self.detection(features, project, carried_det, has_prev)
        det_final = self.sites.detection_logits(det.queries[-1], det.logits[-1])
        det_logits = torch.cat([det.logits[:-1], det_final[None]], 0)
        mp = self.map_decoder(features, project, carried_map, has_prev)
        map_final = self.sites.map_logits(mp.queries[-1], mp.logits[-1])
        map_logits = torch.cat([mp.logits[:-1], map_final[None]], 0)

        objects, map_elements = det.queries[-1], mp.queries[-1]
        agent_scores, map_scores = det_final.detach().sigmoid().max(-1)[0], map_final.detach().sigmoid().max(-1)[0]
        agent_anchor = det.native.detach()
        top_map = topk_rows(map_scores, min(sp.map_topk, map_scores.shape[1]))
        map_sel_points = gather_rows(mp.anchors[-1].detach(), top_map)
        map_motion = gather_rows(self.sites.map_before_motion(map_elements), top_map)
        map_planning = gather_rows(self.sites.map_before_planning(map_elements), top_map)
        prev_status = prev.ego_status * has_prev[:, None] if prev is not None else features.new_zeros(b, 5)
        memory, memory_valid = self.current_memory(prev, has_prev, b, q, features)

        p = self.motion_planner(self.sites.objects_before_motion(objects), agent_anchor, map_motion, map_planning, map_sel_points,
                                features, inputs, prev_status, memory, memory_valid, self.sites.agents_before_planning)
        modes, scores, agents_seen = [p.plan_modes], [p.plan_scores], p.agents_seen
        if self.planning_stages is not None:
            modes, scores, agents_seen = self.planning_stages(p, map_planning, p.map_pos, self.sites.agents_before_planning, inputs.ego_status.float())

        centre = agent_anchor[..., :2]
        motion_trajs = centre[:, :, None, None, :] + p.motion_rel
        best = p.motion_scores.detach().argmax(-1)
        likely = motion_trajs.gather(2, best[:, :, None, None, None].expand(-1, -1, 1, *motion_trajs.shape[3:])).squeeze(2)
        plan_all, _ = hierarchical_select(modes[-1], scores[-1], likely, agent_anchor, agent_scores, sp.collision_threshold)
        plan = plan_all[torch.arange(b, device=plan_all.device), inputs.command]
        map_attention = p.map_attention.new_zeros(b, map_scores.shape[1]).scatter(1, top_map, p.map_attention)

        state = self.next_state(det, mp, objects, map_elements, agent_scores, map_scores, prev, has_prev, memory, memory_valid, p)
        return SparseOutputs(
            det_logits=det_logits, det_boxes=det.anchors, det_queries=objects,
            map_logits=map_logits, map_points=mp.anchors, map_queries=map_elements,
            motion_trajs=motion_trajs, motion_trajs_rel=p.motion_rel, motion_scores=p.motion_scores,
            agent_features=agents_seen, plan_all=plan_all, plan=plan, command=inputs.command,
            bev=state, ego_query=p.ego, ego_agent_attention=p.agent_attention, ego_map_attention=map_attention,
            plan_modes=torch.stack(modes), plan_mode_scores=torch.stack(scores),
            ego_status_pred=p.ego_status, ego_status_target=inputs.ego_status.float(),
        )

    def current_memory(self, prev: BankState | None, has_prev, b: int, q: int, like: torch.Tensor):
        """The memory queue of this frame's Q agents and the ego: (B,Q+1,L,D), valid (B,Q+1,L). The
        carried detections sit in rows 0..Kd-1 (perception.merge_carried), the ego in row Q."""
        lq, kd, d = self.cfg.sparse.queue_length, self.cfg.sparse.temporal_det, self.embed_dim
        memory = like.new_zeros(b, q + 1, lq, d)
        valid = torch.zeros(b, q + 1, lq, dtype=torch.bool, device=like.device)
        if prev is not None:
            memory[:, :kd], memory[:, q] = prev.memory[:, :kd], prev.memory[:, kd]
            valid[:, :kd], valid[:, q] = prev.memory_valid[:, :kd], prev.memory_valid[:, kd]
            valid &= has_prev[:, None, None]
        return memory, valid

    @torch.no_grad()
    def next_state(self, det, mp, objects, map_elements, agent_scores, map_scores, prev, has_prev, memory, memory_valid, p) -> torch.Tensor:
        """The bank this frame carries on: top-Kd detections and top-Km map instances by confidence
        (carried rows decayed, instance_bank.carried_confidence), each agent's memory queue rolled
        by one frame with its final feature, and the predicted ego status. Packed (B,R,F), detached."""
        sp = self.cfg.sparse
        det_conf = carried_confidence(agent_scores, prev.det_conf if prev is not None else None, has_prev, sp.confidence_decay)
        map_conf = carried_confidence(map_scores, prev.map_conf if prev is not None else None, has_prev, sp.confidence_decay)
        di, mi = topk_rows(det_conf, sp.temporal_det), topk_rows(map_conf, sp.temporal_map)
        newest = torch.cat([p.agents, p.ego[:, None]], 1)  # (B,Q+1,D)
        rolled = torch.cat([memory[:, :, 1:], newest[:, :, None]], 2)
        rolled_valid = torch.cat([memory_valid[:, :, 1:], torch.ones_like(memory_valid[:, :, :1])], 2)
        q = objects.shape[1]
        state = BankState(
            det_feat=gather_rows(objects, di), det_anchor=gather_rows(det.native, di), det_conf=gather_rows(det_conf, di),
            map_feat=gather_rows(map_elements, mi), map_points=gather_rows(mp.native, mi), map_conf=gather_rows(map_conf, mi),
            memory=torch.cat([gather_rows(rolled[:, :q], di), rolled[:, q:]], 1),
            memory_valid=torch.cat([gather_rows(rolled_valid[:, :q], di), rolled_valid[:, q:]], 1),
            ego_status=p.ego_status,
        )
        return self.layout.pack(state).detach()


def count_parameters(model: SparseDrive) -> dict[str, int]:
    """Parameters by top-level stage (trainable and frozen together) and the total."""
    out = {name: 0 if getattr(model, name) is None else sum(p.numel() for p in getattr(model, name).parameters()) for name in STAGES}
    out["total"] = sum(p.numel() for p in model.parameters())
    return out
