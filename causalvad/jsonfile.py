"""The JSON files the package writes (AUDIT.json, DRIVE.json, METRICS.json, tables.json, pairs.json,
manifests, run summaries, ...): one reader, so a missing or broken file reads the same from every
command, and one writer, so every file is strict JSON that a browser or ``jq`` reads.

Strict: no bare ``NaN`` / ``Infinity``. A non-finite number is written as ``null`` and, in an
object, a key ``<key>_null_reason`` beside it says what it was ("NaN: not defined on these
frames", "+Infinity"); a list holding one gets ``<key>_null_reason`` naming the entries.
Readers accept ``null`` wherever a number may be undefined.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from causalvad.atomic import atomic_write_text

NULL_REASON = "_null_reason"


def _reason(x: float) -> str:
    if math.isnan(x):
        return "NaN: not defined here (no frames, no pairs or no variation to score)"
    return "+Infinity" if x > 0 else "-Infinity"


def _plain(x):
    """numpy scalars as Python numbers (``json`` does not know them)."""
    item = getattr(x, "item", None)
    if item is not None and not isinstance(x, (str, bytes)) and getattr(x, "shape", None) == ():
        return item()
    return x


def strict(obj):
    """``obj`` with every non-finite float replaced by None and its reason recorded beside it."""
    obj = _plain(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            value = _plain(value)
            out[key] = strict(value)
            reason_key = f"{key}{NULL_REASON}"
            if reason_key in obj:
                continue
            if isinstance(value, float) and not math.isfinite(value):
                out[reason_key] = _reason(value)
            elif isinstance(value, (list, tuple)):
                bad = [i for i, v in enumerate(value) if isinstance(_plain(v), float) and not math.isfinite(_plain(v))]
                if bad:
                    out[reason_key] = f"entries {bad} were {_reason(_plain(value[bad[0]]))}"
        return out
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def dumps(obj, indent: int | None = 1, sort_keys: bool = False) -> str:
    """Strict JSON text of ``obj`` (see the module docstring)."""
    return json.dumps(strict(obj), indent=indent, sort_keys=sort_keys, allow_nan=False, ensure_ascii=False)


def write_json(path, obj, indent: int | None = 1, sort_keys: bool = False) -> Path:
    """Write ``obj`` to ``path`` as strict JSON, atomically, with a final newline; returns ``path``."""
    atomic_write_text(path, dumps(obj, indent=indent, sort_keys=sort_keys) + "\n")
    return Path(path)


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
