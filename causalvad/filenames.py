"""File names from display names: one convention (lower case, '-' between words) for every file a
planner or method names (``OUT/runs``, ``metrics``, ``predictions``, ``audit``, ``drive``,
``highway``), so 'CausalVAD' is ``causalvad-s0`` wherever it lands."""

from __future__ import annotations

import re


def slug(name: str) -> str:
    """A display name as a file-name part: 'CausalVAD (oracle)' -> 'causalvad-oracle', 'VAD' -> 'vad';
    runs of anything but a-z, 0-9 and '.' become one '-'. ValueError when nothing is left."""
    out = re.sub(r"[^a-z0-9.]+", "-", str(name).lower()).strip("-")
    if not out:
        raise ValueError(f"planner name {name!r}: gives an empty file name")
    return out


def seed_stem(name: str, seed: int) -> str:
    """The file stem of one (name, seed): 'VAD', 0 -> 'vad-s0'."""
    return f"{slug(name)}-s{int(seed)}"
