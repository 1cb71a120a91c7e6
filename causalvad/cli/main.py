"""The parser of every stage's commands, and ``main``: parse, set torch's threads where the
command runs torch work, run the handler, and turn the library's input errors into exit status 1."""

from __future__ import annotations

import argparse
import sys

from causalvad import __version__
from causalvad.cli import audit, drive, evaluate, nuscenes, reproduce, train, world
from causalvad.errors import NonFiniteLossError, PeerLostError
from causalvad.threads import apply_threads

# Pipeline order: what `causalvad --help` lists, top to bottom.
STAGES = (world, train, evaluate, audit, drive, reproduce, nuscenes)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="causalvad",
        description="CausalVAD in plain PyTorch: generate the Causal Driving World, train VAD, build the "
                    "confounder dictionary, retrain with PDM/IDM (SCIS) and measure whether the shortcut went away.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run `causalvad COMMAND --help` for the options of each command.",
    )
    parser.add_argument("--version", action="version", version=f"causalvad {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for stage in STAGES:
        stage.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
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
    if args.torch_threads:
        apply_threads(args.threads)  # before any torch work; train.threads > 0 in a run config still wins for train
    try:
        return args.handler(args)
    except (ValueError, OSError, KeyError, NonFiniteLossError, PeerLostError) as e:
        # Errors the library raises for bad input already name the file and field.
        print(f"causalvad {args.command}: error: {e}", file=sys.stderr)
        return 1
