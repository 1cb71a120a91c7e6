"""Checkpoints: atomic writes, loading that runs no code, errors that say what is wrong.

A checkpoint is a dict of tensors and plain values (``torch.load(weights_only=True)`` reads it):
``model`` (state dict), ``optimizer`` (state dict), ``step``, ``epoch``, ``config`` (the run's
config as a plain dict), ``rng`` (torch CPU RNG state), ``best_val``, ``dictionary`` (path and
hash of the confounder dictionary, or None), ``format``.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from causalvad.atomic import atomic_path

FORMAT = "causalvad-checkpoint/1"
REQUIRED = ("format", "model", "step", "epoch", "config")


class CheckpointError(ValueError):
    pass


def save_checkpoint(path, state: dict) -> None:
    try:
        with atomic_path(path) as tmp:
            torch.save({"format": FORMAT, **state}, tmp)
    except OSError as e:  # disk full, folder gone: name the file (the temp file is already removed)
        raise CheckpointError(f"cannot write checkpoint {path}: {e.strerror or e}") from None


def resolve_checkpoint(path) -> Path:
    """A checkpoint file, or a run folder (its best.pt, else last.pt)."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / name).exists():
                return path / name
        raise CheckpointError(f"run folder {path} holds no best.pt or last.pt (was it trained?)")
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    return path


def load_checkpoint(path) -> dict:
    path = resolve_checkpoint(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if "weights_only" in str(e) or "weights only" in str(e).lower():
            # torch's advice here (to load with code execution enabled) is never what a user should do
            first = "it holds something other than tensors and plain values, or is not a torch file at all"
        raise CheckpointError(f"checkpoint {path} is corrupt or not a causalvad checkpoint: {first}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(state).__name__}, expected a dict")
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks field(s) {', '.join(missing)}; expected a file written by `causalvad train`")
    if state["format"] != FORMAT:
        raise CheckpointError(f"checkpoint {path}: field 'format' is {state['format']!r}, expected {FORMAT!r}")
    state["path"] = str(path)
    return state


def load_model_state(model: torch.nn.Module, state_dict: dict, source: str) -> None:
    """Strict load with a message naming the first mismatching parameters."""
    own = model.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    shapes = [f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state_dict and state_dict[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:3]))
        if missing:
            parts.append("missing " + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
        if unexpected:
            parts.append("unexpected " + ", ".join(unexpected[:5]) + (" ..." if len(unexpected) > 5 else ""))
        raise CheckpointError(f"checkpoint {source} does not match this model ({'; '.join(parts)}); was it trained with another preset or SCIS mode?")
    model.load_state_dict(state_dict)
