"""The privileged planner family (``model.arch=privileged``): a PlanT-style transformer over
ground-truth tokens, on VAD's sample contract, sites, outputs and planning losses.

It answers one question for the causal audit: with perception solved (every agent, its box,
velocity, class and past, and every map element, given exactly), does a planner learn the causes
the expert answers? It is the testbed's calibration learner (issue 28), not a competitor to VAD.

Read top to bottom, ``forward`` is:

  Inputs.privileged (GT at t=0) + ego status -> tokens (privileged_tokens.py):
      agents O (B,N,D), map elements M (B,M,D), ego query E (B,D)
  site detection_logits(O, GT class logits), site map_logits(M, GT class logits)   [recorded only]
  O' = site objects_before_motion(O), M' = site map_before_motion(M)
  scene encoder: self-attention over [O'; M'; null] -> agents A (B,N,D), map context (unused)
  motion head on A: K modes x T steps per agent (an auxiliary task, and the agents' futures the
      collision loss reads, as VAD's)
  A' = site agents_before_planning(A), M'' = site map_before_planning(M)
  planning: E cross-attends [A'; M''; null] (``plan_layers`` post-norm layers) -> MLP
      -> 3 commands x 6 steps x 2 offsets, cumulated; the command picks the head

As in VAD the map entering planning is the token M (not the encoder's output): the paper gives
planning its own IDM on M, and ``map_before_planning`` is M'' = IDM(M, Z_a). The null token (a
learned key, always valid) keeps attention defined for a frame with no agent or no map element.

Its CausalVAD is the same SCIS, at the same site names: ``attach_scis`` and ``build-dictionary``
run on it unchanged (the dictionary collector records O and M where they enter the logit sites,
A where it enters ``agents_before_planning``). IDM only (``scis.mode=idm``): the planner has no
classification logits of its own. It reads the GT classes, and the "logits" it hands the logit
sites are fixed +-10 one-hots of them, so PDM there could change no loss and would never learn
(the constraint losses read the class scores without gradient, as VAD's). ``check_scis`` refuses
``scis.mode=pdm`` and ``both`` for this family with that reason. Use ``scis.collect=confident``
(or ``matched``) for its dictionary: padded token rows carry scores of about 0.

Agent history: a pair's two arms are single key frames, so a past derived from earlier key frames
of a store would exist in training and not in the audit's pairs; the past must travel with the
sample. ``DrivingSample.agent_history`` (N,4,2) (optional: positions at t = -2.0 ... -0.5 s in the
ego frame at t=0) carries it, ``collate`` hands it on as ``PrivilegedView.agent_history`` and the
tokens read its last ``history_steps`` frames. A store without it (today's world generator does
not write it yet; nuScenes) gives tokens whose history columns are flagged unknown and zero: the
present box and velocity only, so a braking lead shows through its present speed alone.
``model.privileged.read_history=false`` ignores it where present (the ablation).

Slots: the tokens are cut or padded to ``num_object_queries`` agents and ``num_map_queries`` map
elements, the nearest to the ego first (privileged_tokens.fixed_slots), so every frame's outputs
have one shape, as VAD's queries (smoke 16 / 8, nano 40 / 20; an agent past the Q nearest is not seen).

Outputs are ``PrivilegedOutputs`` (``VADOutputs`` + ``agent_rows``): the detection and map fields hold the ground truth (boxes encoded as
VAD's box code, class logits +-10, polylines normalised), one "layer"; so ``decode``, ``predict``,
the metrics, the audit and the constraint losses read them as they read VAD's. ``bev`` is a
(B,1,D) placeholder (the model is not temporal).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from causalvad.data.batch import Inputs
from causalvad.geometry import DETECTION_CLASSES, MAP_CLASSES, normalize_xy
from causalvad.model.box_code import encode_boxes
from causalvad.model.config import ModelConfig
from causalvad.model.deformable import FFN
from causalvad.model.motion import AttentionLayer
from causalvad.model.privileged_tokens import TokenEmbedding, fixed_slots
from causalvad.model.sites import Sites
from causalvad.model.vad import VADOutputs

STAGES = ("tokens", "encoder", "motion_traj", "motion_score", "planning", "plan_head", "sites")
GT_LOGIT = 10.0  # sigmoid(10) = 0.99995: a GT class reads as certain; padding (-10) as absent


def check_scis(scis_cfg) -> None:
    """Raise ValueError when ``scis_cfg`` asks for PDM, which this family cannot learn (module doc)."""
    if getattr(scis_cfg, "uses_pdm", False):
        raise ValueError(f"scis.mode={scis_cfg.mode!r}: the privileged planner (model.arch=privileged) reads ground-truth "
                         "classes and has no logits for PDM to debias (its logit sites see fixed one-hots, so PDM would "
                         "get no gradient); use scis.mode=idm")


def gt_logits(labels: torch.Tensor, mask: torch.Tensor, num_classes: int) -> torch.Tensor:
    """labels (B,N) int64 (-1 padding), mask (B,N) -> (B,N,C) logits: +10 at the GT class, -10 elsewhere and on padding."""
    onehot = F.one_hot(labels.clamp(min=0), num_classes).float() * mask[..., None].float()
    return GT_LOGIT * (2.0 * onehot - 1.0)


@dataclass
class PrivilegedOutputs(VADOutputs):
    """VADOutputs, and agent_rows (B,Q) int64: the GT row (Targets' box index) each agent slot
    holds, -1 for an empty slot (the motion loss matches slot to row)."""

    agent_rows: torch.Tensor


class SceneEncoder(nn.Module):
    """Post-norm self-attention layers over tokens (B,S,D) with a key padding mask (B,S) (True = padding)."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float, layers: int):
        super().__init__()
        self.attn = nn.ModuleList(nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True) for _ in range(layers))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(layers))
        self.ffn_norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(layers))
        self.ffns = nn.ModuleList(FFN(dim, ffn_dim, dropout) for _ in range(layers))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, padding: torch.Tensor) -> torch.Tensor:
        for attn, norm, ffn, ffn_norm in zip(self.attn, self.norms, self.ffns, self.ffn_norms):
            out = attn(x, x, x, key_padding_mask=padding, need_weights=False)[0]
            x = ffn_norm(ffn(norm(x + self.drop(out))))  # FFN adds its own residual (model/deformable.py)
        return x


class PrivilegedPlanner(nn.Module):
    """``cfg.arch == "privileged"``. ``load_backbone_weights`` is accepted for the engine's
    uniform call and ignored: there is no image backbone."""

    def __init__(self, cfg: ModelConfig, load_backbone_weights: bool = True):
        super().__init__()
        self.cfg = cfg.validate()
        if cfg.arch != "privileged":
            raise ValueError(f"PrivilegedPlanner needs ModelConfig.arch='privileged', got {cfg.arch!r}")
        d, pc = cfg.embed_dim, cfg.privileged
        self.embed_dim = d
        self.k, self.t, self.c = cfg.num_modes, cfg.future_steps, cfg.num_commands
        self.tokens = TokenEmbedding(d, pc.history_steps, use_ego_status=cfg.ego_status != "none", read_history=pc.read_history)
        self.null = nn.Parameter(torch.zeros(1, 1, d))
        self.type_embed = nn.Embedding(3, d)  # agent / map / null: one attention reads all three
        self.encoder = SceneEncoder(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout, pc.encoder_layers)
        self.motion_modes = nn.Embedding(self.k, d)
        self.motion_traj = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, self.t * 2))
        self.motion_score = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, 1))
        self.planning = nn.ModuleList(AttentionLayer(d, cfg.num_heads, cfg.ffn_dim, cfg.dropout) for _ in range(pc.plan_layers))
        self.plan_head = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(inplace=True), nn.Linear(2 * d, 2 * d), nn.ReLU(inplace=True),
                                       nn.Linear(2 * d, self.c * self.t * 2))
        self.sites = Sites()
        self.temporal = False

    def _typed(self, x: torch.Tensor, kind: int) -> torch.Tensor:
        return x + self.type_embed.weight[kind]

    def forward(self, inputs: Inputs, prev_bev: torch.Tensor | None = None) -> VADOutputs:
        view = inputs.privileged
        if view is None:
            raise ValueError("Inputs.privileged is None, but ModelConfig.arch='privileged' reads the ground-truth view "
                             "(data.batch.collate fills it; build Inputs with collate)")
        if ((inputs.command < 0) | (inputs.command >= self.c)).any():
            raise ValueError(f"Inputs.command holds values outside 0..{self.c - 1}")
        view, agent_rows, _ = fixed_slots(view, self.cfg.num_object_queries, self.cfg.num_map_queries)
        objects, map_tokens, ego = self.tokens(view, inputs.ego_status)
        b, n, m = objects.shape[0], objects.shape[1], map_tokens.shape[1]
        agent_mask, map_mask = view.box_mask.bool(), view.map_mask.bool()
        det_logits = self.sites.detection_logits(objects, gt_logits(view.labels, agent_mask, len(DETECTION_CLASSES)))
        map_logits = self.sites.map_logits(map_tokens, gt_logits(view.map_labels, map_mask, len(MAP_CLASSES)))

        null = self.null.expand(b, -1, -1)
        seq = torch.cat([self._typed(self.sites.objects_before_motion(objects), 0),
                         self._typed(self.sites.map_before_motion(map_tokens), 1), self._typed(null, 2)], 1)
        padding = torch.cat([~agent_mask, ~map_mask, agent_mask.new_zeros(b, 1)], 1)
        agents = self.encoder(seq, padding)[:, :n]

        mq = agents[:, :, None] + self.motion_modes.weight[None, None]  # (B,N,K,D)
        motion_rel = self.motion_traj(mq).view(b, n, self.k, self.t, 2).cumsum(-2)
        motion_scores = self.motion_score(mq).squeeze(-1)

        seen = self.sites.agents_before_planning(agents)  # A'
        map_seen = self.sites.map_before_planning(map_tokens)  # M''
        keys = torch.cat([self._typed(seen, 0), self._typed(map_seen, 1), self._typed(null, 2)], 1)
        query = ego[:, None]
        for layer in self.planning:
            query, weights = layer(query, keys, keys, need_weights=True, key_padding_mask=padding)
        plan_all = self.plan_head(query[:, 0]).view(b, self.c, self.t, 2).cumsum(2)
        plan = plan_all[torch.arange(b, device=plan_all.device), inputs.command]

        centre = view.boxes[..., :2].float()
        return PrivilegedOutputs(
            det_logits=det_logits[None], det_boxes=encode_boxes(view.boxes.float(), view.velocities.float())[None],
            det_queries=objects, map_logits=map_logits[None], map_points=normalize_xy(view.map_polylines.float())[None],
            map_queries=map_tokens, motion_trajs=centre[:, :, None, None, :] + motion_rel, motion_trajs_rel=motion_rel,
            motion_scores=motion_scores, agent_features=seen, plan_all=plan_all, plan=plan, command=inputs.command,
            bev=query.new_zeros(b, 1, self.embed_dim), ego_query=query[:, 0],
            ego_agent_attention=weights[:, 0, :n], ego_map_attention=weights[:, 0, n:n + m], agent_rows=agent_rows,
        )


def count_parameters(model: PrivilegedPlanner) -> dict[str, int]:
    """Parameters by top-level stage and the total."""
    out = {name: sum(p.numel() for p in getattr(model, name).parameters()) for name in STAGES}
    out["total"] = sum(p.numel() for p in model.parameters())
    return out
