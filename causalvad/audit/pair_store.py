"""Read a folder of paired interventions (what `causalvad interventions` writes).

Layout: ``PAIRS/pairs.json`` and one store split per intervention (``PAIRS/jaywalker/``, ...).
``pairs.json`` = ``{"interventions": {name: {"kind": "causal"|"spurious", "pairs": n,
"dropped": {...}}}, ...}``; without it the splits are found with ``list_splits`` and each kind is
read from the samples' context. Every sample's ``context`` carries ``pair_id`` (int), ``arm``
("factual" | "intervened"), ``intervention`` (str), ``intervention_kind`` and ``expert_response``
(m). Both arms of a pair share the ego pose, history and status, so their plans live in the
same ego frame and can be subtracted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from causalvad.data.store import list_splits, open_store

KINDS = ("causal", "spurious")
ARMS = ("factual", "intervened")


@dataclass(frozen=True)
class Intervention:
    name: str
    kind: str  # "causal" | "spurious"


def _fail(path, message: str):
    raise ValueError(f"{path}: {message}")


def list_interventions(pairs_dir) -> list[Intervention]:
    """The interventions of ``pairs_dir`` in pairs.json order (else split order)."""
    root = Path(pairs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"--pairs {root}: no such folder; expected the output of `causalvad interventions`")
    index = root / "pairs.json"
    if not index.exists():
        splits = list_splits(root)
        if not splits:
            raise FileNotFoundError(f"--pairs {root}: neither pairs.json nor any store split is there")
        return [Intervention(name, _kind_from_samples(root, name)) for name in splits]
    try:
        table = json.loads(index.read_text()).get("interventions")
    except (json.JSONDecodeError, AttributeError) as e:
        _fail(index, f"not a JSON object with an 'interventions' field ({e})")
    if not isinstance(table, dict) or not table:
        _fail(index, f"field 'interventions' is {table!r}; expected a non-empty {{name: {{kind, pairs}}}} object")
    out = []
    for name, entry in table.items():
        kind = entry.get("kind") if isinstance(entry, dict) else None
        if kind not in KINDS:
            _fail(index, f"field 'interventions.{name}.kind' is {kind!r}; expected one of {KINDS}")
        if not (root / name).is_dir():
            _fail(index, f"intervention {name!r} is listed but {root / name} does not exist")
        out.append(Intervention(name, kind))
    return out


def _kind_from_samples(root: Path, split: str) -> str:
    store = open_store(root, split)
    kind = (store[0].context or {}).get("intervention_kind") if len(store) else None
    if kind not in KINDS:
        _fail(root / split, f"context field 'intervention_kind' of the first sample is {kind!r}; expected one of {KINDS}")
    return kind


def pair_index(samples: list, where) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pair_ids (P,), factual index (P,), intervened index (P,)) into ``samples``, pairs in the
    order their first arm appears. Pairs missing an arm are an error naming the pair."""
    arms: dict[int, dict[str, int]] = {}
    for i, s in enumerate(samples):
        ctx = s.context or {}
        if "pair_id" not in ctx or ctx.get("arm") not in ARMS:
            _fail(where, f"sample {s.token!r}: context fields 'pair_id'/'arm' are {ctx.get('pair_id')!r}/{ctx.get('arm')!r}; "
                         f"expected an int and one of {ARMS}")
        pid, arm = int(ctx["pair_id"]), ctx["arm"]
        if arm in arms.setdefault(pid, {}):
            _fail(where, f"pair_id {pid} has two {arm!r} samples ({samples[arms[pid][arm]].token!r}, {s.token!r})")
        arms[pid][arm] = i
    broken = [pid for pid, a in arms.items() if len(a) != 2]
    if broken:
        _fail(where, f"{len(broken)} pair(s) lack an arm (first: pair_id {broken[0]} has only {list(arms[broken[0]])})")
    ids = np.array(list(arms), dtype=np.int64)
    return ids, np.array([arms[p]["factual"] for p in arms], np.int64), np.array([arms[p]["intervened"] for p in arms], np.int64)


def prefix_for_pairs(samples: list, limit_pairs: int, where) -> int:
    """How many leading samples hold both arms of the first ``limit_pairs`` pairs (0 = all).
    With arms stored next to each other that is 2 x limit_pairs; with all factual arms first
    it is most of the split, which is slower but still right."""
    if limit_pairs <= 0:
        return 0
    ids, fact, intv = pair_index(samples, where)
    keep = slice(0, min(limit_pairs, len(ids)))
    return int(max(fact[keep].max(), intv[keep].max()) + 1) if len(ids) else 0
