"""Checkpoints: atomic writes, loading that runs no code, errors that say what is wrong.

A checkpoint is a dict of tensors and plain values (``torch.load(weights_only=True)`` reads it):
``model`` (state dict), ``optimizer`` (state dict), ``step``, ``epoch``, ``config`` (the run's
config as a plain dict), ``rng`` (torch CPU RNG state), ``dictionary`` (path and hash of the
confounder dictionary, or None), ``format``, ``selected_on`` (None for ``last.pt``; the data a
selected checkpoint was chosen on, "train_holdout" for ``selected.pt``) and ``selection`` (the
run's selection record: select_on, metric, best score and step, held-out scenes). Checkpoints
written before the protocol carry ``best_val`` instead and still load.

``tensor_sha256`` (``state_sha256``) is the SHA-256 of every tensor in the checkpoint, each with
its place in the dict, dtype and shape: checked on every load, so a flipped byte inside a tensor
is an error naming the file, and equal for bit-identical runs. The file itself is written with a
fixed zip root (``archive/``, not the random temp-file name), so identical runs write identical
bytes and the file's own sha256 proves it too. Files written before the hash load unchecked.

Which checkpoint is scored (README "Checkpoints"): a run folder means its final ``last.pt``;
``selected.pt`` only when named. ``check_scorable`` refuses a checkpoint selected on the split
a command is about to score; a legacy ``best.pt`` (chosen by val plan L2, without a record) is
taken as selected on val.
"""

from __future__ import annotations

import hashlib
import pickle
import zipfile
from pathlib import Path

import torch

from causalvad.atomic import atomic_path

FORMAT = "causalvad-checkpoint/1"
REQUIRED = ("format", "model", "step", "epoch", "config")
FINAL = "last.pt"
SELECTED = "selected.pt"
LEGACY_BEST = "best.pt"

#: a checkpoint selected on KEY must not be scored on these splits
SCORED_SPLITS_OF_SELECTION = {"val": ("val",), "train_holdout": ("train",)}


def epoch_checkpoint_name(epoch: int) -> str:
    """The file ``train.keep_epochs`` writes at the end of epoch ``epoch`` (1-based)."""
    return f"epoch-{epoch:03d}.pt"


class CheckpointError(ValueError):
    pass


def state_sha256(state) -> str:
    """SHA-256 over every tensor of a (nested) checkpoint dict: its key path, dtype, shape and raw
    bytes, dict keys in sorted order; plain values and the ``tensor_sha256`` field do not count."""
    digest = hashlib.sha256()

    def walk(obj, where: str) -> None:
        if isinstance(obj, torch.Tensor):
            t = obj.detach().to("cpu").contiguous().reshape(-1)
            digest.update(f"{where}:{t.dtype}:{tuple(obj.shape)}:".encode())
            digest.update(t.view(torch.uint8).numpy().tobytes())
        elif isinstance(obj, dict):
            for key in sorted(obj, key=str):
                if key != "tensor_sha256":
                    walk(obj[key], f"{where}/{key}")
        elif isinstance(obj, (list, tuple)):
            for i, item in enumerate(obj):
                walk(item, f"{where}[{i}]")

    walk(state, "")
    return digest.hexdigest()


def save_checkpoint(path, state: dict) -> None:
    full = {"format": FORMAT, **state}
    full["tensor_sha256"] = state_sha256(full)
    try:
        # through an open file, torch names the zip's root folder "archive", not after the temp file
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            torch.save(full, f)
    except (OSError, RuntimeError) as e:  # disk full (torch raises RuntimeError), folder gone: name the file
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e).strip().splitlines()[0]
        raise CheckpointError(f"cannot write checkpoint {path} (the previous one, if any, is kept): {reason}") from None


def resolve_checkpoint(path) -> Path:
    """A checkpoint file, or a run folder: its final ``last.pt`` (never a selected one)."""
    path = Path(path)
    if path.is_dir():
        if (path / FINAL).exists():
            return path / FINAL
        raise CheckpointError(f"run folder {path} holds no {FINAL} (was it trained?); a run folder means its final "
                              f"checkpoint; give a .pt file to score another")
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
    if "tensor_sha256" in state and state_sha256(state) != state["tensor_sha256"]:
        raise CheckpointError(f"checkpoint {path}: its tensors do not match its field 'tensor_sha256' (the file was altered "
                              "or corrupted after it was written); retrain, or restore the file")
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


def selected_on(state: dict) -> str | None:
    """The data this checkpoint was chosen on: None for a final (or periodic) checkpoint,
    "train_holdout" for ``selected.pt``, "val" for a legacy ``best.pt`` without the record."""
    if "selected_on" in state:
        return state["selected_on"]
    return "val" if Path(str(state.get("path", ""))).name == LEGACY_BEST else None


def how_chosen(state: dict) -> str:
    """"final", or "selected on X"."""
    on = selected_on(state)
    return "final" if on is None else f"selected on {on}"


def describe_checkpoint(state: dict) -> dict:
    """What a command records about the checkpoint it scored."""
    on = selected_on(state)
    record = {"file": str(state.get("path")), "name": Path(str(state.get("path"))).name, "chosen": how_chosen(state),
              "selected_on": on, "step": int(state["step"]), "epoch": int(state["epoch"])}
    if on is not None and "selected_on" not in state:
        record["legacy"] = f"{LEGACY_BEST} without a selection record: written before the checkpoint protocol, chosen by val plan L2"
    return record


def check_scorable(state: dict, split: str, command: str) -> None:
    """Refuse to score ``state`` on ``split`` when it was selected on that split."""
    on = selected_on(state)
    if on is None or split not in SCORED_SPLITS_OF_SELECTION.get(on, (on,)):
        return
    path = Path(str(state.get("path")))
    why = (f"{LEGACY_BEST} was selected on val (a legacy best.pt, written before the checkpoint protocol: chosen by val "
           "plan L2)" if "selected_on" not in state else f"it was selected on {on} (field 'selected_on')")
    raise CheckpointError(f"{command}: checkpoint {path}: {why}; scoring it on split {split!r} would report a number chosen "
                          f"on the very data it is scored on. Score the run's final checkpoint ({path.parent / FINAL}) "
                          f"instead, or a checkpoint selected on train.select_on=train_holdout ({SELECTED})")
