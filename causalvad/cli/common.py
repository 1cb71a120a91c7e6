"""What every stage's commands share: registering a command, and the options several take."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from causalvad.engine.run_config import PRESETS
from causalvad.threads import add_threads_argument

OVERRIDES_HELP = ("key=value overrides of the config (dotted keys, e.g. train.lr=1e-4 model.embed_dim=32); "
                  "an unknown key is an error")


def add_command(sub, name: str, handler, *, torch: bool = False, **parser_kwargs) -> argparse.ArgumentParser:
    """A sub-command ``name`` run by ``handler(args) -> exit status``. ``torch=True``: it runs torch
    work, so it takes ``--threads`` and ``main`` sets torch's threads before the handler runs."""
    parser = sub.add_parser(name, **parser_kwargs)
    parser.set_defaults(handler=handler, torch_threads=torch)
    if torch:
        add_threads_argument(parser)
    return parser


def add_data_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--data STORE``, as every command takes it, plus the store given positionally (the old
    form of `world-stats` and `show`, kept as a deprecated alias). ``resolve_data(args)`` is the
    store; a usage error when neither or two different ones are given."""
    parser.add_argument("--data", default=None, help=help + " (required)")
    parser.add_argument("legacy_data", nargs="?", default=None, metavar="DATA",
                        help="deprecated: the store folder given positionally; use --data")

    def resolve(args) -> str:
        given = [d for d in (args.data, args.legacy_data) if d is not None]
        if not given:
            parser.error("the following arguments are required: --data")
        if len(given) == 2 and given[0] != given[1]:
            parser.error(f"--data {given[0]} and the positional store {given[1]} differ; give --data only")
        if args.data is None:
            print(f"{parser.prog}: note: the positional store is deprecated; use --data {given[0]}", file=sys.stderr)
        return given[0]

    parser.set_defaults(resolve_data=resolve)


def count(minimum: int):
    """An argparse type: an integer >= ``minimum`` (0: a count where 0 means none or all; 1: a
    size), else a usage error naming the value and what was expected."""

    def parse(text):
        try:
            value = int(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below {minimum}; expected an integer >= {minimum}")
        return value

    parse.__name__ = "integer"  # what argparse names in "invalid integer value"
    return parse


def non_negative(text) -> float:
    """An argparse type: a finite number >= 0 (seconds, metres)."""
    try:
        value = float(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (0.0 <= value < float("inf")):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number >= 0")
    return value


def presets_help() -> str:
    """The run presets for a --preset help text."""
    return " | ".join(PRESETS) + " (sparse-*: SparseDrive at that size, model.arch=sparsedrive)"


def parse_planners(items: list[str], kind: str = "AUDIT", writer: str = "causalvad audit --out") -> dict[str, list[Path]]:
    """``--planner`` values ['NAME=a.json,b.json', ...] -> {NAME: [a.json, b.json]}; every file must
    exist (``kind`` and ``writer`` name the files and the command that writes them in errors)."""
    planners: dict[str, list[Path]] = {}
    for item in items:
        name, sep, files = item.partition("=")
        if not sep or not name.strip() or not files.strip():
            raise ValueError(f"--planner {item!r}: expected NAME={kind}.json[,{kind}.json...]")
        if name in planners:
            raise ValueError(f"--planner {name!r} is given twice")
        paths = [Path(f.strip()) for f in files.split(",") if f.strip()]
        for path in paths:
            if not path.is_file():
                raise FileNotFoundError(f"--planner {name}: {kind} file {path} does not exist (write it with `{writer}`)")
        planners[name.strip()] = paths
    return planners


def fit_named_baseline(spec: str, data_dir, seed: int) -> None:
    """A command that scores the ``ego-mlp`` baseline runs its fit step first (what
    ``causalvad fit-ego-mlp`` does; a fit that exists is kept), so scoring itself writes nothing."""
    if spec != "ego-mlp":
        return
    from causalvad.eval.evaluate import fit_ego_mlp, fitted_ego_mlp  # heavy: torch

    if fitted_ego_mlp(data_dir, seed) is None:
        print(f"fitting the ego-mlp baseline (seed {seed}) on {data_dir}/train, as `causalvad fit-ego-mlp` does",
              file=sys.stderr)
    fit_ego_mlp(data_dir, seed)
