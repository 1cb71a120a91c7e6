"""`causalvad predict | evaluate`: a planner's predictions on a split, and their open-loop scores."""

from __future__ import annotations

import sys
from pathlib import Path

from causalvad.atomic import atomic_write_text
from causalvad.cli.common import add_command, count, fit_named_baseline
from causalvad.data.arms_apart import open_pair_split
from causalvad.data.fingerprint import world_record
from causalvad.data.store import open_store
from causalvad.jsonfile import dumps


def register(sub) -> None:
    p = add_command(sub, "fit-ego-mlp", _cmd_fit_ego_mlp, torch=True,
                    help="fit the ego-status MLP baseline (AD-MLP's shortcut) on a store's train split",
                    description="Fit the ego-mlp baseline on DATA's train split and write DATA/baselines/ego-mlp-seedS.pt, "
                                "which `evaluate`, `audit` and `drive --checkpoint ego-mlp` read (they run this step "
                                "themselves when the fit is missing). A fit that exists is kept.")
    p.add_argument("--data", required=True, help="store folder (its train split)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fit (the scoring commands' --seed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = add_command(sub, "predict", _cmd_predict, torch=True,
                    help="run a trained planner over a split and write its predictions (.npz)")
    p.add_argument("--checkpoint", required=True, help="run folder (its final last.pt) or a .pt file (e.g. RUN/selected.pt)")
    p.add_argument("--data", required=True, help="store folder")
    p.add_argument("--split", default="val", help="split to predict (default val; a pairs folder's split is an intervention)")
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--out", help="predictions .npz of --split (arrays documented in causalvad/engine/inference.py)")
    dest.add_argument("--out-dir", metavar="DIR",
                      help="the folder `causalvad audit --predictions DIR` reads: DIR/SPLIT.npz for val and every cf_* "
                           "suite of --data, and DIR/pairs/NAME.npz for every intervention of --pairs")
    p.add_argument("--pairs", default=None, help="with --out-dir: the paired-intervention folder whose splits to predict too")
    p.add_argument("--batch-size", type=count(1), default=8, help="samples per forward")
    p.add_argument("--limit", type=count(0), default=0, help="first N samples only (0 = all)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = add_command(
        sub, "evaluate", _cmd_evaluate, torch=True, help="score a planner on a split: planning L2 / collision, perception, motion",
        description="Score a trained run, a baseline (constant-velocity, ego-mlp) or a predictions file "
                    "(arrays token (N,) and plan (N,6,2)). Writes METRICS.json with planning.L2.{1s,2s,3s,avg}, "
                    "planning.collision.{...} (%), protocol, num_frames, and detection / map / motion blocks for a run, "
                    "and checkpoint: the file scored and how it was chosen (a run folder means its final last.pt; "
                    "a checkpoint selected on the split being scored, such as a legacy best.pt on val, is refused).",
    )
    p.add_argument("--data", required=True, help="store folder")
    p.add_argument("--split", default="val", help="val, or a counterfactual suite (cf_cut_in, ...)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="run folder (its final last.pt), a .pt file (e.g. RUN/selected.pt, chosen "
                                          "on a train holdout), or a baseline: constant-velocity | ego-mlp")
    src.add_argument("--predictions", help="predictions .npz of any planner")
    p.add_argument("--protocol", choices=("stp3", "uniad"), default="stp3",
                   help="stp3: mean over steps up to the horizon (VAD's, default); uniad: value at the horizon")
    p.add_argument("--collision", choices=("grid", "polygon"), default="grid",
                   help="grid: VAD's axis-aligned ego box on a 0.5 m grid (default); polygon: SparseDrive's rotated boxes")
    p.add_argument("--perturb", default=None, help="ego_velocity=FACTOR (0, 0.5, 1.5) or ego_velocity=100mps")
    p.add_argument("--context-noise", default=None, help="agent=MAGNITUDE (ego-agent) or map=MAGNITUDE (ego-map), e.g. agent=0.7")
    p.add_argument("--by", action="append", default=[], metavar="KEY",
                   help="also split the planning metrics by KEY: command (ST/LR), command_name, or any context key "
                        "of the world (intersection, road_type, cut_in, ...); repeatable")
    p.add_argument("--limit", type=count(0), default=0, help="first N samples only (0 = all)")
    p.add_argument("--allow-partial", action="store_true",
                   help="score a predictions file that covers only part of the split (default: refused); "
                        "METRICS.json then records the coverage")
    p.add_argument("--seed", type=int, default=0, help="seed of the context noise and of the ego-mlp baseline")
    p.add_argument("--out", default=None, help="METRICS.json (default: print only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _cmd_fit_ego_mlp(args) -> int:
    from causalvad.eval.evaluate import fit_ego_mlp  # heavy: torch

    if args.seed < 0:
        raise ValueError(f"--seed is {args.seed}; expected 0 or a positive integer")
    print(f"wrote {fit_ego_mlp(args.data, seed=args.seed, progress=not args.quiet)}")
    return 0


def _cmd_predict(args) -> int:
    from causalvad.engine.checkpoint import check_scorable, describe_checkpoint  # heavy: torch
    from causalvad.engine.inference import load_trained, predict, save_predictions  # heavy: torch

    if args.pairs is not None and args.out_dir is None:
        raise ValueError("--pairs goes with --out-dir (one predictions file per intervention); with --out give "
                         "--data PAIRS --split NAME to predict one intervention")
    if args.out_dir is not None and args.limit:
        raise ValueError(f"--limit {args.limit} with --out-dir: the audit reads files that cover every frame of each split "
                         "(its own --limit reads the first N of them); leave --limit out")
    jobs = [(args.data, args.split, args.out)] if args.out is not None else _contract_jobs(args.data, args.pairs, args.out_dir)
    model, _, state = load_trained(args.checkpoint)
    for _, split, _ in jobs:  # its predictions would be scored on the split it was chosen on
        check_scorable(state, split, "predict")
    scored = describe_checkpoint(state)
    print(f"predicting with {scored['file']} ({scored['chosen']}, step {scored['step']})", file=sys.stderr)
    for data, split, out in jobs:
        store = open_pair_split(data, split) if (Path(data) / "pairs.json").is_file() else open_store(data, split)
        preds = predict(model, store, batch_size=args.batch_size, limit=args.limit, progress=not args.quiet)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        save_predictions(out, preds, world=world_record(args.data))
        print(f"wrote {len(preds['token'])} predictions to {out}")
    return 0


def _contract_jobs(data, pairs, out_dir) -> list[tuple[str, str, Path]]:
    """(store folder, split, predictions file) for every file `audit --predictions OUT_DIR` reads."""
    from causalvad.audit.files import predictions_file  # heavy: torch
    from causalvad.audit.run import audit_splits  # heavy: torch
    from causalvad.world.pairs_store import list_interventions  # heavy: the world's simulator (scipy, shapely)

    jobs = [(data, split, predictions_file(out_dir, split)) for split in audit_splits(data)]
    if pairs is not None:
        jobs += [(pairs, i.name, predictions_file(out_dir, i.name, pairs=True)) for i in list_interventions(pairs)]
    return jobs


def evaluate_header(result: dict, split: str) -> str:
    """The first printed line of `evaluate`: source, split, what was perturbed (if anything), frames."""
    changed = [f"{name} {result[key]}" for key, name in (("perturb", "perturbed"), ("context_noise", "context noise"))
               if result.get(key)]
    condition = f", {', '.join(changed)}" if changed else ", clean inputs"
    return (f"{result['source']} on {split}{condition} ({result['num_frames']} frames, protocol {result['protocol']}, "
            f"collision {result['planning']['collision_method']}):")


def _cmd_evaluate(args) -> int:
    from causalvad.eval.evaluate import evaluate  # heavy: torch

    fit_named_baseline(args.checkpoint, args.data, args.seed)
    result = evaluate(args.data, args.split, checkpoint=args.checkpoint, predictions_path=args.predictions,
                      protocol=args.protocol, collision=args.collision, perturb=args.perturb,
                      context_noise=args.context_noise, limit=args.limit, progress=not args.quiet, seed=args.seed,
                      group_by=tuple(args.by), allow_partial=args.allow_partial)
    text = dumps(result, indent=1)
    if args.out:
        atomic_write_text(args.out, text)
    planning = result["planning"]
    print(evaluate_header(result, args.split))
    if result.get("checkpoint"):
        scored = result["checkpoint"]
        print(f"  checkpoint    {scored['file']} ({scored['chosen']}, step {scored['step']})")
    print("  L2 (m)        " + "  ".join(f"{h} {planning['L2'][h]:.3f}" for h in ("1s", "2s", "3s", "avg")))
    print("  collision (%) " + "  ".join(f"{h} {planning['collision'][h]:.2f}" for h in ("1s", "2s", "3s", "avg")))
    coverage = result["coverage"]
    if coverage["partial"]:
        print(f"  coverage      PARTIAL: {coverage['frames_predicted']} of {coverage['frames_expected']} frames "
              f"({100 * coverage['fraction']:.1f} %)")
    for key, groups in result.get("planning_by", {}).items():
        for name, metrics in groups.items():
            print(f"  {key}={name:<12} L2 avg {metrics['L2']['avg']:.3f} m, collision avg {metrics['collision']['avg']:.2f} % ({metrics['num_frames']} frames)")
    if args.out:
        print(f"wrote {args.out}")
    return 0
