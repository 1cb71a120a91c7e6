"""`causalvad reproduce`: the paper's whole pipeline on the embedded world, as OUT/report.md."""

from __future__ import annotations

from causalvad.cli.common import add_command


def register(sub) -> None:
    p = add_command(
        sub, "reproduce", _cmd_reproduce, torch=True, help="the main job: world -> VAD -> dictionary -> CausalVAD -> every table, as DIR/report.md",
        description="Generate the world (or reuse it), train the VAD baseline, build the confounder dictionary, "
                    "train CausalVAD from scratch, evaluate both and the baselines, and write DIR/report.md, "
                    "DIR/tables.json and DIR/figures/. Resumes: a finished stage is not redone.",
    )
    p.add_argument("--preset", choices=("smoke", "nano"), default="nano", help="smoke: minutes, numbers mean nothing; nano: the embedded default (about an hour on 2 cores)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seeds", type=int, default=1, help="train N seeds of each model and report mean +- std")
    p.add_argument("--full", action="store_true", help="also the ablations (PDM/IDM, dictionary sizes, clustering algorithms, which queries the dictionary clusters), "
                                                       "the heuristic de-confounders and the closed loop at 100 routes")
    p.add_argument("--closed-loop", action="store_true", help="also the closed-loop and zero-shot tables (20 routes; --full: 100); "
                                                         "every planner but CausalVAD is driven while CausalVAD trains (make demo sets it)")
    p.add_argument("--data", default=None, help="reuse this world store instead of generating OUT/world")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="trainings that need only a world (every seed's VAD and oracle) run up to N at once, the "
                        "--threads split between them; then CausalVAD trains beside the scoring of every other planner "
                        "(default: --threads, so one thread each on a 2-core machine, where two 1-thread trainings make "
                        "1.1-1.3x the samples/s of one 2-thread training); 1: one thing at a time")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help="run config overrides applied to every model, e.g. train.epochs=2")


def _cmd_reproduce(args) -> int:
    import torch  # heavy: torch

    from causalvad.reproduce.pipeline import reproduce  # heavy: torch

    if args.jobs is not None and args.jobs < 1:
        raise SystemExit(f"--jobs is {args.jobs}; expected a positive integer (trainings at once)")
    report = reproduce(args.preset, args.out, seeds=args.seeds, full=args.full, closed_loop=args.closed_loop, data_dir=args.data,
                       overrides=args.overrides, progress=not args.quiet, jobs=args.jobs or torch.get_num_threads())
    print(f"wrote {report}")
    return 0
