"""Training configuration (the paper's optimiser and schedule; sizes set per preset)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class TrainConfig:
    """AdamW lr 2e-4, weight decay 0.01, grad clip 35, cosine schedule with linear warm-up (VAD).

    ``max_steps`` > 0 overrides ``epochs``. ``val_every_epochs``: a val pass (loss and plan L2)
    after every N epochs and at the end, written to the log and TensorBoard only: it never
    chooses a checkpoint. ``checkpoint_every_steps`` bounds the work lost to an interruption.
    ``threads`` > 0 sets torch's CPU threads for the run and wins over the command's ``--threads``;
    0 (the default) keeps ``--threads`` (its default: ``OMP_NUM_THREADS``, else the cores the
    process may use; causalvad/threads.py). ``amp``: ``none`` (fp32) or ``bf16`` (autocast of the
    forward and the loss, on CPU or CUDA; engine/precision.py).

    Checkpoint protocol (engine/selection.py). The checkpoint every command scores by default is
    the final one, ``last.pt`` (VAD reports the last epoch). ``select_on``:
      none           (default) no model selection; no other checkpoint is written.
      train_holdout  ``holdout_fraction`` of the train split's *scenes* (whole scenes, drawn
                     from ``seed``) is held out of the training sampler and scored by plan L2
                     at every val pass; the best so far is ``selected.pt``. The held-out scene
                     list is recorded in every checkpoint and in summary.json. Selection never
                     looks at val or any split a command scores.
    """

    epochs: int = 60
    max_steps: int = 0
    batch_size: int = 1
    lr: float = 2e-4
    weight_decay: float = 0.01
    grad_clip: float = 35.0
    warmup_steps: int = 500
    warmup_ratio: float = 1.0 / 3.0  # mmcv's default warm-up starts at lr / 3
    min_lr_ratio: float = 1e-3  # VAD's cosine ends at lr * 1e-3
    backbone_lr_mult: float = 0.1
    seed: int = 0
    log_every_steps: int = 10
    val_every_epochs: int = 1
    checkpoint_every_steps: int = 200
    keep_epochs: bool = False  # also keep epoch-NNN.pt at each epoch's end (learning curves; see above)
    max_val_samples: int = 0  # 0 = the whole val split
    threads: int = 0
    device: str = "auto"  # auto | cpu | cuda
    amp: str = "none"  # none | bf16: autocast of the forward and the loss (engine/precision.py)
    ego_dropout: float = 0.0  # probability of zeroing a sample's ego status in training (engine/ego_dropout.py)
    # VAD's queue: a temporal model trains on each frame with the previous BEV chained, without
    # gradient, over the up to queue_length-1 frames before it in its scene (engine/temporal_queue.py);
    # 1 = no history. Inert (no cost) for a model that reads no previous BEV.
    queue_length: int = 3
    select_on: str = "none"  # none | train_holdout (see the checkpoint protocol above)
    holdout_fraction: float = 0.05  # share of the train scenes held out when select_on=train_holdout
    # the interventional control (engine/pair_mix.py): a pairs folder of `causalvad interventions` drawn from
    # the train SCM; pair_share of the train frames are replaced by both arms of its pairs, same frame budget.
    # 0.30: picked once among 0.05 / 0.175 / 0.30 on pairs held out of both the training and the audit
    # pairs (results/privileged-bite-nano.md); VAD's control takes the same share.
    pairs: str = ""  # "" = no pairs
    pair_share: float = 0.30
    # key-frame weighting (engine/keyframe_weight.py, Wen et al.): each frame's imitation loss weighted by
    # 1 + keyframe_weight * min(action change / keyframe_scale, keyframe_cap), normalised to mean 1 per batch
    keyframe_weight: float = 0.0  # 0 = off
    keyframe_scale: float = 1.0  # m/s^2
    keyframe_cap: float = 5.0


SELECT_ON = ("none", "train_holdout")


_POSITIVE_INTS = ("batch_size", "log_every_steps", "val_every_epochs", "checkpoint_every_steps", "queue_length")
_NON_NEGATIVE_INTS = ("max_steps", "warmup_steps", "max_val_samples", "threads", "seed")
_FLAGS = {"epochs": "--epochs", "max_steps": "--max-steps"}


def check_train_config(cfg: TrainConfig) -> None:
    """Raise ``ValueError`` naming the first ``train.*`` value a run cannot start with."""

    def bad(name, expected):
        flag = f" ({_FLAGS[name]})" if name in _FLAGS else ""
        raise ValueError(f"train.{name}{flag} is {getattr(cfg, name)!r}; expected {expected}")

    for name in _POSITIVE_INTS:
        if getattr(cfg, name) < 1:
            bad(name, "a positive integer")
    for name in _NON_NEGATIVE_INTS:
        if getattr(cfg, name) < 0:
            bad(name, "0 or a positive integer" + (" (0 = train for train.epochs)" if name == "max_steps" else ""))
    if cfg.max_steps == 0 and cfg.epochs < 1:
        bad("epochs", "a positive integer (or set train.max_steps > 0)")
    for name in ("lr", "grad_clip"):
        if not (math.isfinite(getattr(cfg, name)) and getattr(cfg, name) > 0):
            bad(name, "a finite number > 0")
    for name in ("weight_decay", "backbone_lr_mult"):
        if not (math.isfinite(getattr(cfg, name)) and getattr(cfg, name) >= 0):
            bad(name, "a finite number >= 0")
    for name in ("warmup_ratio", "min_lr_ratio"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            bad(name, "a number in [0, 1]")
    if not 0.0 <= cfg.ego_dropout <= 1.0:
        bad("ego_dropout", "a probability in [0, 1]")
    if cfg.device not in ("auto", "cpu", "cuda"):
        bad("device", "auto, cpu or cuda")
    if cfg.amp not in ("none", "bf16"):
        bad("amp", "none (fp32) or bf16 (bfloat16 autocast)")
    if cfg.select_on not in SELECT_ON:
        bad("select_on", "none (report the final checkpoint, no selection) or train_holdout (select on scenes "
                         "held out of train); selecting on val or any scored split is not offered")
    if cfg.pairs and not 0.0 < cfg.pair_share < 1.0:
        bad("pair_share", "a fraction in (0, 1) of the train frames replaced by pair arms, e.g. 0.30")
    for name in ("keyframe_weight", "keyframe_cap"):
        if not (isinstance(getattr(cfg, name), (int, float)) and getattr(cfg, name) >= 0):
            bad(name, "a number >= 0 (keyframe_weight 0 = off)")
    if not (isinstance(cfg.keyframe_scale, (int, float)) and cfg.keyframe_scale > 0):
        bad("keyframe_scale", "an acceleration > 0 in m/s^2, e.g. 1.0")
    if not (isinstance(cfg.holdout_fraction, (int, float)) and 0.0 < cfg.holdout_fraction < 1.0):
        bad("holdout_fraction", "a fraction in (0, 1) of the train scenes, e.g. 0.05")


# The privileged planner (~160 k parameters, no sensors): 12 epochs of batch 32 (3000 steps, ~0.3 s each on
# one loaded core); lr 1e-3 (a small transformer from scratch); queue_length 1: it reads no previous frame.
PRIVILEGED_NANO_TRAIN = TrainConfig(epochs=12, batch_size=32, warmup_steps=100, log_every_steps=25, checkpoint_every_steps=500,
                                    max_val_samples=500, queue_length=1, lr=1e-3)


def train_preset(name: str) -> TrainConfig:
    presets = {
        # smoke: a handful of steps, for tests
        "smoke": TrainConfig(epochs=1, max_steps=4, batch_size=2, warmup_steps=2, log_every_steps=1, checkpoint_every_steps=2),
        # nano: the embedded default; sized so the baseline trains in about 10 minutes on 2 cores.
        # queue_length 3 costs nothing with nano's raster encoder (not temporal); with
        # model.raster_temporal=true it costs ~+22% per step at batch 8 on one thread (~+13% for 2:
        # most of it is the fusion itself), and 3 keeps the trained-on previous BEV itself fused.
        "nano": TrainConfig(epochs=3, batch_size=8, warmup_steps=100, log_every_steps=10, checkpoint_every_steps=200, max_val_samples=500,
                            queue_length=3),
        # tiny: VAD-tiny's schedule (8 GPUs x batch 1 in the paper; set batch_size per GPU); VAD-tiny's queue_length=3
        "tiny": TrainConfig(epochs=60, batch_size=1, warmup_steps=500, queue_length=3),
    }
    # SparseDrive trains on the schedule of the VAD preset of its size
    for size in ("smoke", "nano", "tiny"):
        presets[f"sparse-{size}"] = presets[size]
    # the privileged planner (GT tokens): smoke's steps; nano PRIVILEGED_NANO_TRAIN (sized below)
    presets["privileged-smoke"] = presets["smoke"]
    presets["privileged-nano"] = PRIVILEGED_NANO_TRAIN
    if name not in presets:
        raise ValueError(f"unknown train preset {name!r}; presets: {', '.join(presets)}")
    return presets[name]
