"""`causalvad train | build-dictionary | profile`: training a planner, stage 1 of SCIS, and its cost."""

from __future__ import annotations

from pathlib import Path

from causalvad.cli.common import OVERRIDES_HELP, add_command, count, presets_help
from causalvad.config import ConfigError, apply_overrides
from causalvad.data.out_folder import check_out_folder
from causalvad.engine.run_config import load_run_config, run_preset
from causalvad.jsonfile import dumps


def register(sub) -> None:
    presets = presets_help()
    p = add_command(sub, "train", _cmd_train, torch=True,
                    help="train VAD (--scis none) or CausalVAD (--scis both|pdm|idm) from scratch",
                    description="Train a planner. Single process, or `torchrun --nproc_per_node N -m causalvad train ...` "
                                "for DDP (gloo on CPU, nccl on GPU). Writes RUN/config.yaml, log.jsonl, tensorboard/, last.pt (the final checkpoint, "
                                "the one every command scores), summary.json; with train.select_on=train_holdout also "
                                "selected.pt, chosen on scenes held out of train.")
    p.add_argument("--data", required=True, help="store folder with train (and val) splits")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--preset", default=None, help=f"{presets} (model size and schedule; default nano)")
    p.add_argument("--epochs", type=int, default=None, help="epochs over the train split (default: the preset's)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N optimiser steps (overrides --epochs)")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN from its last.pt: alone, with its saved config.yaml; with options, they must match it "
                        "(re-running the command that started an interrupted run also resumes it)")
    p.add_argument("--scis", choices=("none", "pdm", "idm", "both"), default=None, help="intervention modules (default: none, the VAD baseline)")
    p.add_argument("--dictionary", default=None, help="confounder dictionary (required with --scis other than none)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help=OVERRIDES_HELP)

    p = add_command(sub, "build-dictionary", _cmd_build_dictionary, torch=True,
                    help="stage 1: cluster a trained baseline's queries into the confounder dictionary")
    p.add_argument("--checkpoint", required=True, help="the trained baseline (run folder or .pt)")
    p.add_argument("--data", required=True, help="store folder (one forward pass over its train split)")
    p.add_argument("--out", required=True, help="dictionary file (.safetensors)")
    p.add_argument("--k", default=None, help="k_o,k_m,k_a (default 10,3,6)")
    p.add_argument("--algorithm", choices=("kmeans++", "kmeans", "kmedoids"), default=None, help="clustering (default kmeans++, the paper's)")
    p.add_argument("--seed", type=int, default=None, help="clustering seed (default: scis.seed)")
    p.add_argument("--batch-size", type=count(1), default=8, help="samples per forward")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help="scis.* overrides, e.g. scis.collect=confident")

    p = add_command(sub, "profile", _cmd_profile, torch=True,
                    help="parameters by stage and forward latency, VAD beside CausalVAD")
    p.add_argument("--preset", default="nano", help=f"{presets} (default nano)")
    p.add_argument("--repeats", type=int, default=10, help="timed forwards per model")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--amp", choices=("none", "bf16"), default="none", help="none: fp32 (default); bf16: bfloat16 autocast")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("overrides", nargs="*", help=OVERRIDES_HELP)


def _cmd_train(args) -> int:
    from causalvad.engine.train import train  # heavy: torch

    for flag, value in (("--epochs", args.epochs), ("--max-steps", args.max_steps)):
        if value is not None and value < 1:
            raise ValueError(f"{flag} is {value}; expected a positive integer")
    check_out_folder(args.out, "train", "a run folder", own="training run")  # --out RUN resumes RUN
    extra = []
    if args.epochs is not None:
        extra += [f"train.epochs={args.epochs}", "train.max_steps=0"]
    if args.max_steps is not None:
        extra.append(f"train.max_steps={args.max_steps}")
    if args.scis is not None:
        extra.append(f"scis.mode={args.scis}")
    saved = Path(args.out) / "config.yaml"
    if args.resume:
        # `--resume`: the run's saved config.yaml, with only what was typed over it, so train()
        # can list no difference the user did not type (a preset's defaults never enter)
        if not saved.is_file():
            raise ValueError(f"--resume: {saved} does not exist; {args.out} holds no run to resume")
        cfg = load_run_config(saved)
        if args.preset is not None and args.preset != cfg.preset:
            raise ValueError(f"--resume: --preset {args.preset} does not match the run in {args.out} (preset: saved "
                             f"{cfg.preset!r}); drop --preset to continue with its saved {saved}, or choose another --out")
        cfg = apply_overrides(cfg, [*args.overrides, *extra])
    else:
        # the options as given; on an interrupted run folder train() checks that they match the
        # saved config, so re-running the original command resumes
        cfg = apply_overrides(run_preset(args.preset or "nano", args.overrides), extra)
    dictionary = args.dictionary
    if dictionary is not None and cfg.scis.mode == "none":
        raise ValueError(f"--dictionary {dictionary} is given with scis.mode=none (the VAD baseline reads no dictionary); "
                         "add --scis both|pdm|idm, or leave --dictionary out")
    if dictionary is None and cfg.scis.mode != "none" and (Path(args.out) / "last.pt").exists():
        dictionary = _recorded_dictionary(args.out)
    summary = train(cfg, args.data, args.out, resume=args.resume, dictionary_path=dictionary, progress=not args.quiet)
    print(dumps(summary, indent=1))
    return 0


def _recorded_dictionary(run_dir):
    from causalvad.engine.checkpoint import load_checkpoint  # heavy: torch

    record = load_checkpoint(Path(run_dir) / "last.pt").get("dictionary")
    return record["path"] if record else None


def _cmd_build_dictionary(args) -> int:
    from causalvad.engine.dictionary_pipeline import build_dictionary_from_checkpoint  # heavy: torch

    overrides = [_scis_override(o) for o in args.overrides]  # each checked as typed, before the model is loaded
    if args.k is not None:
        overrides.append(f"scis.k=[{args.k}]")
    if args.algorithm is not None:
        overrides.append(f"scis.algorithm={args.algorithm}")
    if args.seed is not None:
        overrides.append(f"scis.seed={args.seed}")
    dictionary = build_dictionary_from_checkpoint(args.checkpoint, args.data, args.out, overrides,
                                                  batch_size=args.batch_size, progress=not args.quiet)
    print(f"wrote {args.out}: k={tuple(dictionary.k)} algorithm={dictionary.algorithm} width={dictionary.embed_dim}")
    return 0


def _scis_override(typed: str) -> str:
    """``typed`` (``scis.KEY=VALUE`` or ``KEY=VALUE``) as a scis.* override; an error names the key
    as the user typed it."""
    key = typed.split("=", 1)[0].strip()
    if "." in key and not key.startswith("scis."):
        raise ValueError(f"build-dictionary override {typed!r}: {key!r} is not a scis.* key; build-dictionary takes "
                         f"scis.* overrides only (e.g. scis.collect=confident): the {key.split('.')[0]}.* options belong "
                         "to the training of the baseline")
    override = typed if typed.startswith("scis.") else f"scis.{typed}"
    try:
        apply_overrides(run_preset("nano"), [override])
    except ConfigError as e:
        raise ConfigError(f"build-dictionary override {typed!r}: {e}") from None
    return override


def _cmd_profile(args) -> int:
    from causalvad.engine.profile import format_profile, profile  # heavy: torch

    if args.repeats < 1:
        raise ValueError(f"--repeats is {args.repeats}; expected a positive integer")
    result = profile(run_preset(args.preset, args.overrides), repeats=args.repeats, device=args.device, amp=args.amp)
    print(dumps(result, indent=1) if args.json else format_profile(result))
    return 0
