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
