"""What a folder already is (a world store, a pairs folder, a training run), so a command's
``--out`` never writes into another command's output.

``folder_kind(path)`` recognises the three by the files their writers leave: a store has a
sub-folder with a ``manifest.json`` (``data/store.py``), a pairs folder a ``pairs.json`` beside its
intervention splits (or splits whose manifests name an intervention) (``world/pairs_store.py``), a training run a ``last.pt``, ``log.jsonl`` or
``summary.json`` with its ``config.yaml`` (``engine/train.py``). ``check_out_folder`` refuses an
``--out`` that is a file, or that is or lies inside one of them, except the command's own kind
(``train --out RUN`` resumes RUN), and is called before anything is created.

Imports: the base floor only.
"""

from __future__ import annotations

import json
from pathlib import Path

RUN_FILES = ("last.pt", "log.jsonl")


def folder_kind(path) -> str | None:
    """"pairs folder", "world store", "training run" or None for ``path`` (a folder or not)."""
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / "pairs.json").is_file():
        return "pairs folder"
    if any((path / name).is_file() for name in RUN_FILES) or ((path / "summary.json").is_file() and (path / "config.yaml").is_file()):
        return "training run"
    try:
        manifests = [child / "manifest.json" for child in sorted(path.iterdir()) if (child / "manifest.json").is_file()]
    except OSError:
        return None
    if not manifests:
        return None
    try:  # an interrupted `interventions` has its splits but not yet its pairs.json
        meta = json.loads(manifests[0].read_text()).get("meta") or {}
    except (OSError, ValueError, AttributeError):
        meta = {}
    return "pairs folder" if isinstance(meta, dict) and "intervention" in meta else "world store"


def check_out_folder(out, command: str, writes: str, own: str | None = None) -> None:
    """Raise ValueError when ``--out`` ``out`` of ``command`` (which writes ``writes``, e.g. "a
    run folder") is a file, or is or lies inside a world store, pairs folder or training run that
    is not of kind ``own`` (``out`` itself may be of kind ``own``: a resume)."""
    out = Path(out)
    if out.is_file():
        raise ValueError(f"{command} --out {out} is a file; expected {writes} (a folder): give a folder path")
    resolved = out.resolve()
    for place in (resolved, *resolved.parents):
        kind = folder_kind(place)
        if kind is None or (place == resolved and kind == own):
            continue
        where = "is" if place == resolved else "lies inside"
        raise ValueError(f"{command} --out {out} {where} the {kind} {place}; {command} writes {writes}: "
                         "give it a folder of its own, outside other commands' outputs")
