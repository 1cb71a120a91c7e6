"""The `causalvad` command. Every sub-command is a thin shell over a library function.

    causalvad generate --out worlds/nano --preset nano
    causalvad world-stats worlds/nano
    causalvad world-stats worlds/nano --compare worlds/oracle   (generated with decorrelated=true)
    causalvad train --data worlds/nano --out runs/vad --preset nano
    causalvad build-dictionary --checkpoint runs/vad --data worlds/nano --out runs/dict.safetensors
    causalvad train --data worlds/nano --out runs/causalvad --preset nano --scis both --dictionary runs/dict.safetensors
    causalvad evaluate --data worlds/nano --split val --checkpoint runs/causalvad --out metrics.json
    causalvad reproduce --preset nano --out demo
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

OVERRIDES_HELP = "key=value overrides of the config (dotted keys, e.g. train.lr=1e-4 model.embed_dim=32); an unknown key is an error"


def _presets_help() -> str:
    """The run presets for a --preset help text, read from config.PRESETS."""
    from causalvad.config import PRESETS

    return " | ".join(PRESETS) + " (sparse-*: SparseDrive at that size, model.arch=sparsedrive)"


def _parser() -> argparse.ArgumentParser:
    presets_help = _presets_help()
    parser = argparse.ArgumentParser(
        prog="causalvad",
        description="CausalVAD in plain PyTorch: generate the Causal Driving World, train VAD, build the "
                    "confounder dictionary, retrain with PDM/IDM (SCIS) and measure whether the shortcut went away.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run `causalvad COMMAND --help` for the options of each command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("generate", help="generate a Causal Driving World store")
    p.add_argument("--out", required=True, help="store folder (one sub-folder per split)")
    p.add_argument("--preset", default="nano", help="world size: smoke (seconds, for tests), nano (the embedded default), full")
    p.add_argument("--splits", nargs="+", default=None, help="splits to generate (default: all: train, val and the counterfactual suites)")
    p.add_argument("--seed", type=int, default=None, help="world seed (default: the preset's)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("overrides", nargs="*", help="world knobs as key=value, e.g. ego_inertia=0.5 straight_bias=0")

    p = sub.add_parser("world-stats", help="print the confounding statistics of each split of a store")
    p.add_argument("data", help="store folder")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--compare", metavar="DATA_B", default=None,
                   help="a second store: print both side by side (columns A train, B train, A val, B val, ...)")

    p = sub.add_parser("show", help="plot one sample: BEV (map, boxes, futures, ego plan) beside its cameras")
    p.add_argument("data", help="store folder")
    p.add_argument("--split", default="val")
    p.add_argument("--index", type=int, default=0)
    p.add_argument("--out", required=True, help="PNG file")

    p = sub.add_parser("train", help="train VAD (--scis none) or CausalVAD (--scis both|pdm|idm) from scratch",
                       description="Train a planner. Single process, or `torchrun --nproc_per_node N -m causalvad train ...` "
                                   "for DDP (gloo on CPU, nccl on GPU). Writes RUN/config.yaml, log.jsonl, tensorboard/, last.pt (the final checkpoint, "
                                   "the one every command scores), summary.json; with train.select_on=train_holdout also "
                                   "selected.pt, chosen on scenes held out of train.")
    p.add_argument("--data", required=True, help="store folder with train (and val) splits")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--preset", default=None, help=f"{presets_help} (model size and schedule; default nano)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--max-steps", type=int, default=None, help="stop after N optimiser steps (overrides --epochs)")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN from its last.pt: alone, with its saved config.yaml; with options, they must match it "
                        "(re-running the command that started an interrupted run also resumes it)")
    p.add_argument("--scis", choices=("none", "pdm", "idm", "both"), default=None, help="intervention modules (default: none, the VAD baseline)")
    p.add_argument("--dictionary", default=None, help="confounder dictionary (required with --scis other than none)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help=OVERRIDES_HELP)

    p = sub.add_parser("predict", help="run a trained planner over a split and write its predictions (.npz)")
    p.add_argument("--checkpoint", required=True, help="run folder (its final last.pt) or a .pt file (e.g. RUN/selected.pt)")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--out", required=True, help="predictions .npz (arrays documented in the README)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--limit", type=int, default=0, help="first N samples only (0 = all)")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("build-dictionary", help="stage 1: cluster a trained baseline's queries into the confounder dictionary")
    p.add_argument("--checkpoint", required=True, help="the trained baseline (run folder or .pt)")
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True, help="dictionary file (.safetensors)")
    p.add_argument("--k", default=None, help="k_o,k_m,k_a (default 10,3,6)")
    p.add_argument("--algorithm", choices=("kmeans++", "kmeans", "kmedoids"), default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("overrides", nargs="*", help="scis.* overrides, e.g. scis.collect=confident")

    p = sub.add_parser("profile", help="parameters by stage and forward latency, VAD beside CausalVAD")
    p.add_argument("--preset", default="nano", help=f"{presets_help} (default nano)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--amp", choices=("none", "bf16"), default="none", help="none: fp32 (default); bf16: bfloat16 autocast")
    p.add_argument("--json", action="store_true")
    p.add_argument("overrides", nargs="*", help=OVERRIDES_HELP)

    from causalvad.eval.commands import add_eval_commands

    add_eval_commands(sub)

    from causalvad.audit.commands import add_audit_commands

    add_audit_commands(sub)

    from causalvad.sim.commands import add_sim_commands

    add_sim_commands(sub)

    from causalvad.world.pairs_command import add_interventions_command

    add_interventions_command(sub)

    p = sub.add_parser("export-nuscenes", help="write a store split as a nuScenes dataset the official devkit opens")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--out", required=True, help="nuScenes dataroot to write")
    p.add_argument("--version", default="v1.0-mini")

    p = sub.add_parser("convert-nuscenes", help="build a store from a nuScenes dataroot with the nuscenes-devkit")
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", default="v1.0-trainval")
    p.add_argument("--out", required=True, help="store folder to write")
    p.add_argument("--split", default="train", help="train | val | mini_train | mini_val (an export of the world: export)")
    p.add_argument("--images", choices=("lazy", "copy"), default="lazy",
                   help="lazy: the store references the camera JPEGs and reads them on access (default); copy: decode them into the shards")

    from causalvad.threads import TORCH_COMMANDS, add_threads_argument

    for name in TORCH_COMMANDS:  # every command that runs torch work takes --threads (causalvad/threads.py)
        add_threads_argument(sub.choices[name])
    return parser


def _cmd_generate(args) -> int:
    from causalvad.config import apply_overrides
    from causalvad.world.config import world_preset
    from causalvad.world.generate import generate_world

    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed is {args.seed}; expected 0 or a positive integer")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers is {args.workers}; expected a positive integer")
    cfg = apply_overrides(world_preset(args.preset), args.overrides)
    if args.seed is not None:
        cfg = apply_overrides(cfg, [f"seed={args.seed}"])
    counts = generate_world(args.out, cfg, splits=args.splits, workers=args.workers)
    print(json.dumps(counts, indent=1))
    return 0


def _cmd_world_stats(args) -> int:
    from causalvad.world.stats import compare_world_stats, format_world_stats, format_world_stats_compare, world_stats

    if args.compare is not None:
        compared = compare_world_stats(args.data, args.compare)
        print(json.dumps(compared, indent=1) if args.json else format_world_stats_compare(compared))
        return 0
    stats = world_stats(args.data)
    print(json.dumps(stats, indent=1) if args.json else format_world_stats(stats))
    return 0


def _cmd_show(args) -> int:
    from causalvad.data.store import open_store
    from causalvad.viz.sample_plot import plot_sample

    store = open_store(args.data, args.split)
    if not -len(store) <= args.index < len(store):
        raise ValueError(f"--index {args.index} is out of range: split {args.split!r} of {args.data} has {len(store)} "
                         f"samples (indices 0..{len(store) - 1})")
    plot_sample(store[args.index], args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_train(args) -> int:
    from causalvad.config import apply_overrides, load_run_config, run_preset
    from causalvad.engine.train import train

    for flag, value in (("--epochs", args.epochs), ("--max-steps", args.max_steps)):
        if value is not None and value < 1:
            raise ValueError(f"{flag} is {value}; expected a positive integer")
    options = args.overrides or args.epochs is not None or args.max_steps is not None or args.scis is not None or args.preset is not None
    if args.resume and not options:
        # `--data D --out R --resume`: the run's saved config.yaml as it is
        cfg = load_run_config(Path(args.out) / "config.yaml")
    else:
        # the options as given; with --resume (or on an interrupted run folder) train() checks
        # that they match the saved config, so re-running the original command resumes
        cfg = run_preset(args.preset or "nano", args.overrides)
        extra = []
        if args.epochs is not None:
            extra += [f"train.epochs={args.epochs}", "train.max_steps=0"]
        if args.max_steps is not None:
            extra.append(f"train.max_steps={args.max_steps}")
        if args.scis is not None:
            extra.append(f"scis.mode={args.scis}")
        cfg = apply_overrides(cfg, extra)
    dictionary = args.dictionary
    if dictionary is None and cfg.scis.mode != "none" and (Path(args.out) / "last.pt").exists():
        dictionary = _recorded_dictionary(args.out)
    summary = train(cfg, args.data, args.out, resume=args.resume, dictionary_path=dictionary, progress=not args.quiet)
    print(json.dumps(summary, indent=1))
    return 0


def _recorded_dictionary(run_dir):
    from causalvad.engine.checkpoint import load_checkpoint

    record = load_checkpoint(Path(run_dir) / "last.pt").get("dictionary")
    return record["path"] if record else None


def _cmd_predict(args) -> int:
    from causalvad.data.store import open_store
    from causalvad.engine.inference import load_trained, predict, save_predictions

    from causalvad.engine.checkpoint import check_scorable, describe_checkpoint

    model, _, state = load_trained(args.checkpoint)
    check_scorable(state, args.split, "predict")  # its predictions would be scored on the split it was chosen on
    scored = describe_checkpoint(state)
    print(f"predicting with {scored['file']} ({scored['chosen']}, step {scored['step']})", file=sys.stderr)
    preds = predict(model, open_store(args.data, args.split), batch_size=args.batch_size, limit=args.limit, progress=not args.quiet)
    save_predictions(args.out, preds)
    print(f"wrote {len(preds['token'])} predictions to {args.out}")
    return 0


def _cmd_build_dictionary(args) -> int:
    from causalvad.scis.pipeline import build_dictionary_from_checkpoint

    overrides = [o if o.startswith("scis.") else f"scis.{o}" for o in args.overrides]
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


def _cmd_profile(args) -> int:
    from causalvad.config import run_preset
    from causalvad.engine.profile import format_profile, profile

    if args.repeats < 1:
        raise ValueError(f"--repeats is {args.repeats}; expected a positive integer")
    result = profile(run_preset(args.preset, args.overrides), repeats=args.repeats, device=args.device, amp=args.amp)
    print(json.dumps(result, indent=1) if args.json else format_profile(result))
    return 0


def _cmd_export_nuscenes(args) -> int:
    from causalvad.data.nuscenes_export import export_nuscenes

    print(json.dumps(export_nuscenes(args.data, args.split, args.out, version=args.version), indent=1))
    return 0


def _cmd_convert_nuscenes(args) -> int:
    from causalvad.data.nuscenes_convert import convert_nuscenes

    print(json.dumps(convert_nuscenes(args.dataroot, args.version, args.out, split=args.split, images=args.images), indent=1))
    return 0


COMMANDS = {
    "generate": _cmd_generate, "world-stats": _cmd_world_stats, "show": _cmd_show, "train": _cmd_train,
    "predict": _cmd_predict, "build-dictionary": _cmd_build_dictionary, "profile": _cmd_profile,
    "export-nuscenes": _cmd_export_nuscenes, "convert-nuscenes": _cmd_convert_nuscenes,
}


def main(argv=None) -> int:
    parser = _parser()
    # key=value overrides may stand anywhere after the command, not only at the end
    args, extra = parser.parse_known_args(argv)
    stray = [a for a in extra if not ("=" in a and not a.startswith("-") and hasattr(args, "overrides"))]
    if stray:
        parser.error(f"unrecognized arguments: {' '.join(stray)}")
    if extra:
        args.overrides = list(args.overrides or []) + extra
    if args.command is None:
        parser.print_help()
        return 2
    from causalvad.engine.train import NonFiniteLossError, PeerLostError

    handler = COMMANDS.get(args.command) or getattr(args, "handler", None)
    if hasattr(args, "threads"):
        from causalvad.threads import apply_threads

        apply_threads(args.threads)  # before any torch work; train.threads > 0 in a run config still wins for train
    try:
        return handler(args)
    except (ValueError, OSError, KeyError, NonFiniteLossError, PeerLostError) as e:
        # Errors the library raises for bad input already name the file and field.
        print(f"causalvad {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
