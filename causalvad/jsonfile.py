"""Reading the JSON files the package writes (AUDIT.json, DRIVE.json, ...): one reader, so a
missing or broken file reads the same from every command."""

from __future__ import annotations

import json
from pathlib import Path


def read_json(path, kind: str, writer: str):
    """The parsed contents of ``path``; a missing file or invalid JSON is an error naming the
    file, what it should be (``kind``, e.g. "DRIVE.json") and the command that writes it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {kind} (it does not exist; write it with `{writer}`)")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not JSON, so not a {kind} ({e})") from None
