"""Model and loss configuration: plain dataclasses and the presets ``smoke``, ``nano``, ``tiny``.

``tiny`` follows VAD-tiny as ../shared/VAD_SPEC.md gives it (6 cameras 640x384, ResNet-50 C5,
one-level FPN 256, BEV 100x100 at 256-d with FFN 512, 3 BEV layers, 300 object queries,
100x20 map queries, 6 modes x 6 steps). ``nano`` keeps every stage at a width that trains on
a 2-core CPU (raster BEV encoder by default; ``bev_encoder="camera"`` switches to the
BEVFormer-style camera encoder with the small CNN backbone). ``smoke`` is the smallest, for tests.

Ego status (the leak users ask about) enters through exactly one field, ``ego_status``:
  "none"            nothing of the ego's motion reaches the model's features (the CAN-bus MLP
                    is not built). Note: the camera encoder's temporal self-attention still
                    aligns the previous BEV by the ego motion read from ``can_bus[0:3]`` and
                    ``can_bus[17]`` (geometry only, and only when a previous BEV is given).
  "can_bus"         VAD-tiny: the 18-d CAN-bus vector goes through an MLP 18 -> D/2 -> D
                    (ReLU, LayerNorm) added to every BEV query (camera and raster encoders).
                    The BEV then carries the ego's velocity, acceleration and yaw rate, which
                    every decoder (planning included) can read: the ego-status shortcut.
  "can_bus_planner" as "can_bus", and the 5-d ``ego_status`` (vx, vy, ax, ay, yaw rate) is
                    also concatenated to the planner's ego feature before the trajectory MLP
                    (VAD's "ego_lcf_feat" variant, the AD-MLP-like shortcut).
``Inputs.ego_history`` is never read (VAD-tiny's ego history encoder is off), and the driving
command only selects the planning head.

Image normalisation (camera encoder), a known trap with checkpoints: images arrive RGB uint8;
with ``image_bgr`` the channels are reversed first; then ``(pixel - image_mean) / image_std`` per
channel on 0..255 values (mean and std in the order the network sees). Every preset uses
torchvision's RGB ImageNet statistics, mean (123.675, 116.28, 103.53) and std (58.395, 57.12,
57.375): that is VAD-tiny's exact ``img_norm_cfg`` (``to_rgb=True``: RGB, what its torchvision
ImageNet ResNet-50 was trained on), and it keeps inputs near unit scale for the backbones
trained from scratch. ``image_bgr=True`` with mean (103.530, 116.280, 123.675) and std (1, 1, 1)
is the caffe-style alternative, for a checkpoint or backbone trained that way.

Backbone weights: ``backbone_weights`` is a torchvision-format ImageNet ResNet-50 state dict
(``resnet50-0676ba61.pth``, the file VAD's ``torchvision://resnet50`` names; ``.safetensors``
too when the safetensors package is installed), read when a model is built for training
(``VAD(cfg)``, ``causalvad train ... model.backbone_weights=PATH``). Building a model to load a
checkpoint into (``load_trained``, resuming) does not read it: the checkpoint holds the weights
and the file need not exist there. ``frozen_bn`` keeps its meaning, VAD's ``norm_eval`` (the
BatchNorm statistics and affine terms stay fixed), and with ``frozen_stages`` it applies only
when ``backbone_weights`` is set: a random ResNet (no weights, which is logged at build) trains
every layer with ordinary BatchNorm, since frozen random statistics would make BatchNorm the
identity (see causalvad/model/backbone.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from causalvad.geometry import DETECTION_CLASSES

EGO_STATUS_MODES = ("none", "can_bus", "can_bus_planner")
ARCHS = ("vad", "sparsedrive", "privileged")
BEV_ENCODERS = ("raster", "camera")
BACKBONES = ("resnet50", "small_cnn")


@dataclass
class LossConfig:
    """Every weight of VAD_SPEC "Losses" plus the thresholds the definitions name.

    Normalisation (mmdet's ``avg_factor`` convention, which VAD uses): classification focal
    losses are summed over queries and classes and divided by the number of matched ground
    truths (at least 1); box L1 and map-point L1 are summed over their coordinates and divided
    by the same count; motion L1 is summed over valid steps and coordinates of the best mode and
    divided by the number of matched agents; planning imitation (``plan_l1_norm`` "all_heads", as
    VAD's ``loss_plan_reg``) is the L1 over all three command heads weighted by command one-hot x
    step mask, divided by every entry (B x 3 x T x 2); the three constraint losses are means over
    valid (sample, step) (the collision loss over valid (sample, step, axis)).

    The choices where VAD's code and ours could differ are fields, VAD's behaviour the default:
    ``plan_l1_norm``, ``boundary_crossing_rule``, ``constraint_detach_perception``,
    ``collision_classes``, ``motion_best_mode_at``, ``map_polygon_both_directions`` (see
    ``causalvad.model.losses``).
    """

    det_cls: float = 2.0
    det_box: float = 0.25
    # What the motion and planning L1 compare: "offsets" = per-step displacements, as VAD does
    # (its heads regress offsets and its L1 runs on them); "positions" = the cumulated positions
    # the L2 metric scores (an option: an offset error repeated over 6 steps costs 6x in L2).
    trajectory_target: str = "offsets"
    map_cls: float = 2.0
    map_pts: float = 1.0
    map_dir: float = 0.005
    motion_reg: float = 0.2
    motion_cls: float = 0.2
    plan_imitation: float = 1.0
    plan_boundary: float = 1.0
    plan_collision: float = 1.0
    plan_lane_dir: float = 0.5
    focal_gamma: float = 2.0
    focal_alpha: float = 0.25
    # Hungarian costs: detection focal 2.0 + L1 0.25 on the first 8 code dims (VAD_SPEC);
    # map focal 2.0 + ordered-points L1 1.0 (VAD's MapHungarianAssigner3D: our choice to restate).
    det_match_cls: float = 2.0
    det_match_box: float = 0.25
    map_match_cls: float = 2.0
    map_match_pts: float = 1.0
    det_code_weights: tuple = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
    # Constraint losses (VAD): score thresholds and distances in metres.
    constraint_score_threshold: float = 0.5
    boundary_margin_m: float = 1.0
    collision_radius_m: float = 3.0
    collision_x_m: float = 1.5
    collision_y_m: float = 3.0
    lane_radius_m: float = 2.0
    # Planning L1 denominator: "all_heads" (VAD: every entry of the three heads, B*3*T*2, so a
    # sample's weight does not depend on its mask) | "commanded_valid" (the commanded head's
    # valid entries only: 3x larger, and a short valid future weighs as much as a full one).
    plan_l1_norm: str = "all_heads"
    # VAD's PlanMapBoundLoss: from the first step whose segment (from the previous step, from the
    # origin for step 1) crosses a segment of its nearest boundary, that step's and every later
    # step's boundary loss is 0 (past a boundary, pushing away from it would push back across).
    boundary_crossing_rule: bool = True
    # False (VAD): the constraint losses back-propagate into the predicted map points, box centres
    # and agent trajectories they read (scores, thresholds, best modes select, without gradient);
    # True: they read all perception detached and only push the plan.
    constraint_detach_perception: bool = False
    # Predicted classes that count as vehicles for the collision loss (VAD: index <= 4).
    collision_classes: tuple = ("car", "truck", "construction_vehicle", "bus", "trailer")
    # Motion best mode: the smallest distance at the "final" step (VAD; masked, so an agent whose
    # final step is invalid gets mode 0, and every matched agent gets a mode target) or at each
    # agent's "last_valid" step (agents with no valid step get no mode target).
    motion_best_mode_at: str = "final"
    # Map GT orders of a polygon: False = one direction, P-1 shifts (VAD's v2); True = both (2(P-1)).
    map_polygon_both_directions: bool = False

    def __post_init__(self):
        for name, allowed in (("plan_l1_norm", ("all_heads", "commanded_valid")),
                              ("motion_best_mode_at", ("final", "last_valid"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"LossConfig.{name} is {getattr(self, name)!r}; expected one of {allowed}")

        for c in self.collision_classes:
            if not (c in DETECTION_CLASSES or str(c).isdigit() and int(c) < len(DETECTION_CLASSES)):
                raise ValueError(f"LossConfig.collision_classes holds {c!r}; expected names or indices of {DETECTION_CLASSES}")


@dataclass
class SparseConfig:
    """The SparseDrive family (``ModelConfig.arch="sparsedrive"``, causalvad/model/sparse/).

    The instance counts and widths it shares with VAD are ModelConfig's own fields:
    ``num_object_queries`` detection instances, ``num_map_queries`` map instances of ``map_points``
    points, ``det_layers`` / ``map_layers`` refinement layers, ``embed_dim``, ``num_modes``.
    ``plan_stages`` 1 is SparseDrive (the parallel motion planner); N > 1 is SparseDrive-I, whose
    plan is refined over N stages, each attending to the agents updated with their predicted
    motion (causalvad/model/sparse/iterative.py gives the definition).
    """

    learned_keypoints: int = 6            # per detection anchor, beside its 7 fixed box keypoints (SparseDrive: 6)
    temporal_det: int = 8                 # detection instances the bank carries to the next frame (SparseDrive: 600 of 900)
    temporal_map: int = 4                 # map instances carried (SparseDrive: 33 of 100)
    confidence_decay: float = 0.6         # a carried instance keeps max(decay * old confidence, new) (SparseDrive: 0.6)
    queue_length: int = 2                 # previous frames in each agent's / the ego's instance memory queue (SparseDrive: 4)
    motion_layers: int = 1                # joint agent / ego interaction layers (SparseDrive: 3)
    map_topk: int = 6                     # map instances the agents and the ego read (SparseDrive: 10)
    plan_modes: int = 6                   # trajectory modes per driving command (SparseDrive: 6, 3 commands x 6 = 18)
    plan_stages: int = 1                  # 1 = SparseDrive (parallel); N > 1 = SparseDrive-I (N planning stages)
    collision_threshold: float = 0.5      # agents whose detection score reaches this count in the rescoring (> 1: rescoring off)
    ego_status_weight: float = 1.0        # L1 on the ego status predicted from the ego feature (sparse_loss)
    plan_cls_weight: float = 0.5          # focal loss on the planning mode scores (SparseDrive: 0.5)


@dataclass
class PrivilegedConfig:
    """The privileged planner family (``ModelConfig.arch="privileged"``, causalvad/model/privileged.py):
    a PlanT-style transformer over ground-truth agent, map and ego tokens. Widths are ModelConfig's
    (``embed_dim``, ``ffn_dim``, ``num_heads``, ``dropout``, ``num_modes``, ``future_steps``)."""

    encoder_layers: int = 2               # self-attention layers over the agent and map tokens
    plan_layers: int = 1                  # ego-query cross-attention layers over [A'; M''; null]
    history_steps: int = 4                # agent past positions per token (0.5 s apart), when the batch has them
    read_history: bool = True             # false: the tokens never read DrivingSample.agent_history (present state only)


@dataclass
class ModelConfig:
    """One VAD planner. D = ``embed_dim``; BEV grid ``bev_h`` rows (along y) x ``bev_w`` columns."""

    arch: str = "vad"                     # "vad" | "sparsedrive" (the ``sparse`` section) | "privileged" (``privileged``)
    # what the planner sees (for sparsedrive: the sensor its instances read, no dense BEV is built)
    bev_encoder: str = "raster"           # "raster" | "camera"
    ego_status: str = "can_bus"           # "none" | "can_bus" | "can_bus_planner" (see module doc)
    # widths
    embed_dim: int = 64
    ffn_dim: int = 128
    num_heads: int = 4
    dropout: float = 0.1
    # BEV
    bev_h: int = 50
    bev_w: int = 50
    bev_layers: int = 3                   # camera encoder layers (TSA -> norm -> SCA -> norm -> FFN -> norm)
    tsa_points: int = 4                   # temporal self-attention points per head
    sca_points: int = 8                   # spatial cross-attention points per head (split over pillar heights)
    pillar_heights: tuple = (-1.5, -0.5, 0.5, 1.5)  # metres (ego frame z)
    raster_channels: int = 3
    raster_width: int = 32                # hidden channels of the raster CNN
    raster_temporal: bool = False         # raster encoder fuses the previous BEV, ego-motion warped (bev_raster.py)
    # cameras
    backbone: str = "small_cnn"           # "resnet50" | "small_cnn"
    image_h: int = 64                     # images are resized to this (intrinsics scaled along)
    image_w: int = 176
    image_bgr: bool = False               # reverse RGB -> BGR before normalising (caffe style; VAD-tiny: False)
    image_mean: tuple = (123.675, 116.28, 103.53)
    image_std: tuple = (58.395, 57.12, 57.375)
    backbone_weights: str = ""            # ImageNet ResNet-50 state dict, torchvision keys (module doc); "" = random
    frozen_stages: int = 1                # ResNet with backbone_weights: 1 freezes stem + layer1 (VAD); 0 none
    frozen_bn: bool = True                # ResNet with backbone_weights: VAD's norm_eval (BN statistics and affine fixed)
    small_cnn_width: int = 32
    # detection
    num_object_queries: int = 50
    det_layers: int = 3
    det_points: int = 4
    num_classes: int = 10
    # map
    num_map_queries: int = 20
    map_points: int = 10                  # point queries per element; outputs are resampled to 20 (tiny: 20)
    map_layers: int = 3
    map_attn_points: int = 4
    map_self_attention: str = "decoupled"  # "full" (VAD/MapTR, tiny) | "decoupled" (MapTRv2: 10x cheaper, nano)
    num_map_classes: int = 3
    # motion / planning
    num_modes: int = 6
    future_steps: int = 6
    num_commands: int = 3
    # planning's key selection (planning.py): VAD's query_thresh (VAD-tiny 0.0 = read every
    # query) and query_use_fix_pad (a zero "null" key always present; needed when the threshold
    # can mask every key)
    planning_query_threshold: float = 0.0
    planning_null_token: bool = False
    # the map keys' position in planning (planning.py): "nearest_point" (VAD) | "polyline"
    planning_map_keys: str = "nearest_point"
    # which map elements motion reads (motion.py): "near_confident" (VAD) | "all"
    motion_map_keys: str = "near_confident"
    motion_map_threshold: float = 0.5
    motion_map_distance: float = 0.2      # normalised BEV units, VAD's dis_thresh
    ego_status_dim: int = 5
    can_bus_dim: int = 18
    loss: LossConfig = field(default_factory=LossConfig)
    sparse: SparseConfig = field(default_factory=SparseConfig)
    privileged: PrivilegedConfig = field(default_factory=PrivilegedConfig)

    def validate(self) -> "ModelConfig":
        if self.arch not in ARCHS:
            raise ValueError(f"ModelConfig.arch is {self.arch!r}; expected one of {ARCHS}")
        if self.arch == "sparsedrive":
            sp = self.sparse
            for name in ("queue_length", "motion_layers", "map_topk", "plan_modes", "plan_stages"):
                if getattr(sp, name) < 1:
                    raise ValueError(f"ModelConfig.sparse.{name} is {getattr(sp, name)}; expected a positive integer")
            if not 0 <= sp.temporal_det < self.num_object_queries:
                raise ValueError(f"ModelConfig.sparse.temporal_det is {sp.temporal_det}; expected 0 .. num_object_queries-1 ({self.num_object_queries - 1})")
            if not 0 <= sp.temporal_map < self.num_map_queries:
                raise ValueError(f"ModelConfig.sparse.temporal_map is {sp.temporal_map}; expected 0 .. num_map_queries-1 ({self.num_map_queries - 1})")
            if not 0.0 <= sp.confidence_decay <= 1.0:
                raise ValueError(f"ModelConfig.sparse.confidence_decay is {sp.confidence_decay}; expected a number in [0, 1]")
        if self.arch == "privileged":
            for name in ("encoder_layers", "plan_layers", "history_steps"):
                if getattr(self.privileged, name) < 1:
                    raise ValueError(f"ModelConfig.privileged.{name} is {getattr(self.privileged, name)}; expected a positive integer")
        if self.bev_encoder not in BEV_ENCODERS:
            raise ValueError(f"ModelConfig.bev_encoder is {self.bev_encoder!r}; expected one of {BEV_ENCODERS}")
        if self.ego_status not in EGO_STATUS_MODES:
            raise ValueError(f"ModelConfig.ego_status is {self.ego_status!r}; expected one of {EGO_STATUS_MODES}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"ModelConfig.backbone is {self.backbone!r}; expected one of {BACKBONES}")
        for name in ("embed_dim", "num_heads", "ffn_dim", "num_object_queries", "num_map_queries"):
            value = getattr(self, name, None)
            if value is not None and value < 1:
                raise ValueError(f"ModelConfig.{name} (model.{name}) is {value}; expected a positive integer")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ModelConfig.dropout (model.dropout) is {self.dropout}; expected a probability in [0, 1)")
        if self.embed_dim % self.num_heads or self.embed_dim % 2:
            raise ValueError(f"ModelConfig.embed_dim={self.embed_dim} must be even and divisible by num_heads={self.num_heads}")
        if self.sca_points % len(self.pillar_heights):
            raise ValueError(f"ModelConfig.sca_points={self.sca_points} must be a multiple of len(pillar_heights)={len(self.pillar_heights)}")
        if self.map_self_attention not in ("full", "decoupled"):
            raise ValueError(f"ModelConfig.map_self_attention is {self.map_self_attention!r}; expected 'full' or 'decoupled'")
        if not 0.0 <= self.planning_query_threshold < 1.0:
            raise ValueError(f"ModelConfig.planning_query_threshold is {self.planning_query_threshold}; expected a score in [0, 1)")
        if self.planning_query_threshold > 0.0 and not self.planning_null_token:
            raise ValueError("ModelConfig.planning_query_threshold > 0 needs planning_null_token=true (a frame with no query "
                             "above the threshold would leave the ego query nothing to attend to)")
        if self.motion_map_keys not in ("near_confident", "all"):
            raise ValueError(f"ModelConfig.motion_map_keys is {self.motion_map_keys!r}; expected 'near_confident' or 'all'")
        if self.planning_map_keys not in ("nearest_point", "polyline"):
            raise ValueError(f"ModelConfig.planning_map_keys is {self.planning_map_keys!r}; expected 'nearest_point' or 'polyline'")
        if self.loss.trajectory_target not in ("offsets", "positions"):
            raise ValueError(f"LossConfig.trajectory_target is {self.loss.trajectory_target!r}; expected 'offsets' or 'positions'")
        if self.backbone_weights and (self.bev_encoder != "camera" or self.backbone != "resnet50"):
            raise ValueError(f"ModelConfig.backbone_weights is set ({self.backbone_weights}), but only the camera encoder's "
                             f"ResNet-50 reads it; this config has bev_encoder={self.bev_encoder!r}, backbone={self.backbone!r}")
        if len(self.image_mean) != 3 or len(self.image_std) != 3:
            raise ValueError("ModelConfig.image_mean and image_std must hold 3 values (R, G, B)")
        return self


def _smoke() -> ModelConfig:
    return ModelConfig(
        embed_dim=32, ffn_dim=64, num_heads=4, dropout=0.0,
        bev_h=20, bev_w=10, bev_layers=1, raster_width=16,
        image_h=32, image_w=64, small_cnn_width=16,
        num_object_queries=16, det_layers=2, num_map_queries=8, map_layers=2,
    )


def _nano() -> ModelConfig:
    # dropout 0: a few epochs over ~8000 samples underfit rather than overfit, and dropout
    # costs CPU time (VAD-tiny's 0.1 stays in ``tiny``)
    # 30 map elements: the world draws up to ~20 in range and a DETR-style matcher wants spare queries.
    # 2 detection / 2 map decoder layers and a 16-channel raster CNN: ~170 ms per training step at
    # batch 8 on 2 cores (3 + 3 layers and 32 channels: ~260 ms), so the nano schedule fits ~10 min.
    # L1 on positions, not VAD's per-step offsets: on a 4000-sample nano world after 600 steps the
    # val plan L2 at 1/2/3 s was 0.60/0.90/1.36 m with positions vs 0.86/1.37/1.95 m with offsets
    # (constant velocity: 0.37/1.06/2.05 m). ``tiny`` keeps VAD's offsets.
    return ModelConfig(dropout=0.0, num_map_queries=30, det_layers=2, map_layers=2, raster_width=16,
                       loss=LossConfig(trajectory_target="positions"))


def _tiny() -> ModelConfig:
    return ModelConfig(
        bev_encoder="camera", backbone="resnet50",
        embed_dim=256, ffn_dim=512, num_heads=8, dropout=0.1,
        bev_h=100, bev_w=100, bev_layers=3, tsa_points=4, sca_points=8,
        image_h=384, image_w=640,
        image_bgr=False, image_mean=(123.675, 116.28, 103.53), image_std=(58.395, 57.12, 57.375),  # VAD-tiny img_norm_cfg
        num_object_queries=300, det_layers=3, det_points=4,
        num_map_queries=100, map_points=20, map_layers=3, map_attn_points=4, map_self_attention="full",
    )


def _sparse(base: ModelConfig, **sparse) -> ModelConfig:
    """SparseDrive on ``base``'s sensors and sizes. Ego status as SparseDrive handles it: predicted
    from the ego feature, nothing read from the CAN bus (``ego_status="none"``; the switch works as for VAD)."""
    return replace(base, arch="sparsedrive", ego_status="none", sparse=SparseConfig(**sparse))


def _sparse_smoke() -> ModelConfig:
    return _sparse(_smoke(), temporal_det=8, temporal_map=4, map_topk=4)


def _sparse_nano() -> ModelConfig:
    return _sparse(_nano(), temporal_det=32, temporal_map=10, map_topk=10)


def _sparse_tiny() -> ModelConfig:
    # SparseDrive-S's counts scaled to VAD-tiny's instances: 2/3 of the detections carried (600 of 900),
    # a third of the map (33 of 100), 3 joint layers, a memory queue of 4 frames, 10 map instances read.
    return _sparse(_tiny(), temporal_det=200, temporal_map=33, queue_length=4, motion_layers=3, map_topk=10)


def _privileged_smoke() -> ModelConfig:
    return replace(_smoke(), arch="privileged", privileged=PrivilegedConfig(encoder_layers=1, plan_layers=1))


def _privileged_nano() -> ModelConfig:
    # ~160 k parameters: 64-d, 2 encoder layers, 1 planning layer; positions L1 as nano. Slots: 40 agents and
    # 20 map elements (the default nano world holds at most 34 agents and 20 map elements in range per frame:
    # none is cut); every slot costs compute (50 + 30 slots: 0.46 s per batch-32 step on one loaded core, 32 + 24: 0.26 s)
    return replace(_nano(), arch="privileged", num_object_queries=40, num_map_queries=20,
                   privileged=PrivilegedConfig(encoder_layers=2, plan_layers=1))


PRESETS = {"smoke": _smoke, "nano": _nano, "tiny": _tiny,
           "sparse-smoke": _sparse_smoke, "sparse-nano": _sparse_nano, "sparse-tiny": _sparse_tiny,
           "privileged-smoke": _privileged_smoke, "privileged-nano": _privileged_nano}


def model_preset(name: str) -> ModelConfig:
    """The named preset (a fresh ModelConfig); unknown names raise ValueError listing them."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; presets are {', '.join(PRESETS)}")
    return PRESETS[name]().validate()


def with_changes(cfg: ModelConfig, **changes) -> ModelConfig:
    return replace(cfg, **changes).validate()
