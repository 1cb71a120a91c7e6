"""World fingerprints: which world (store) a derived file was made on, and the checks where two meet.

A store's fingerprint is the SHA-256 of, for every complete split, its manifest's ``meta`` (the
generator, seed and world config) and its shards' sha256s in order: read from the manifests
alone (no shard is hashed again), the same whichever order the splits are listed or were
written, and different as soon as one knob, seed or shard differs. Each split has its own
fingerprint too (``world_splits``), so a world that gains a split later (``generate --splits``)
is still the same world for a file made on its earlier splits.

Every derived file records ``world_record(store)``: ``{"world_fingerprint": hex,
"world_splits": {split: hex}}`` (predictions, pairs.json, AUDIT.json, DRIVE.json, METRICS.json,
dictionaries, run summaries). Where two meet, ``check_same_world`` (a file against ``--data``)
and ``check_same_records`` (files compared with each other) decide, with one policy:

- same world: accepted, ``{"status": "match"}``;
- another world: ``WorldMismatchError`` naming both files and both fingerprints, unless
  ``allow_mismatch`` (then ``{"status": "mismatch allowed", ...}`` for the output to record);
- a file with no fingerprint (written before fingerprints, or by a planner outside the package):
  accepted with a warning on stderr and ``{"status": "unrecorded", "warning": ...}`` recorded.

Imports: the store (data/) and the base floor.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from causalvad.data.store import StoreError, _read_manifest, list_splits

FIELD = "world_fingerprint"
SPLITS_FIELD = "world_splits"
PAIRS_FIELD = "pairs_fingerprint"  # a pairs folder's own fingerprint (``world/pairs_world.py``)


class WorldMismatchError(ValueError):
    """Two files (or a file and ``--data``) come from different worlds."""


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def split_fingerprint(root, split: str) -> str | None:
    """The fingerprint of one split of the store at ``root``; None while it is incomplete."""
    manifest = _read_manifest(Path(root) / split)
    if not manifest.get("complete"):
        return None
    shards = manifest.get("shards") or {}
    hashes = [shards[k].get("sha256") for k in sorted(shards, key=int)]
    return _digest({"meta": manifest.get("meta"), "shards": hashes})


def split_fingerprints(root) -> dict[str, str]:
    """{split: fingerprint} of every complete split of the store at ``root``."""
    out = {}
    for split in list_splits(root):
        fp = split_fingerprint(root, split)
        if fp is not None:
            out[split] = fp
    return out


def world_fingerprint(root) -> str:
    """The fingerprint of the store at ``root`` (hex SHA-256 over every complete split)."""
    splits = split_fingerprints(root)
    if not splits:
        raise StoreError(f"{root}: no complete split, so no world to fingerprint (generate one with `causalvad generate`)")
    return _digest(splits)


def world_record(root) -> dict:
    """What a derived file records about the store it was made on."""
    splits = split_fingerprints(root)
    if not splits:
        raise StoreError(f"{root}: no complete split, so no world to fingerprint (generate one with `causalvad generate`)")
    return {FIELD: _digest(splits), SPLITS_FIELD: splits}


def record_arrays(record: dict) -> dict:
    """``record`` as two 0-d string arrays, for an .npz (a predictions file)."""
    return {FIELD: np.array(record[FIELD]), SPLITS_FIELD: np.array(json.dumps(record[SPLITS_FIELD], sort_keys=True))}


def record_of_arrays(arrays: dict) -> dict | None:
    """The record ``record_arrays`` wrote into an .npz's arrays; None when it holds none."""
    if FIELD not in arrays:
        return None
    try:
        splits = json.loads(str(arrays[SPLITS_FIELD])) if SPLITS_FIELD in arrays else {}
    except json.JSONDecodeError:
        splits = {}
    return {FIELD: str(arrays[FIELD]), SPLITS_FIELD: splits if isinstance(splits, dict) else {}}


def record_of(obj) -> dict | None:
    """The world record held in a parsed JSON object (its two fields), or None."""
    if not isinstance(obj, dict) or not obj.get(FIELD):
        return None
    return {FIELD: obj[FIELD], SPLITS_FIELD: obj.get(SPLITS_FIELD) or {}}


def same_world(a: dict, b: dict) -> bool:
    """Two records name one world: equal fingerprints, or every split both hold is the same
    (one of them was made before the world gained a split)."""
    if a.get(FIELD) == b.get(FIELD):
        return True
    sa, sb = a.get(SPLITS_FIELD) or {}, b.get(SPLITS_FIELD) or {}
    common = set(sa) & set(sb)
    return bool(common) and all(sa[s] == sb[s] for s in common)


def _unrecorded(file, what: str) -> dict:
    warning = (f"{file} records no world fingerprint (written before fingerprints, or outside the package): "
               f"it is {what} unchecked; regenerate it to have it checked")
    print(f"warning: {warning}", file=sys.stderr)
    return {"status": "unrecorded", "warning": warning}


def check_same_world(recorded: dict | None, file, data, allow_mismatch: bool = False, current: dict | None = None) -> dict:
    """Check that ``file`` (whose record is ``recorded``: a dict holding ``world_fingerprint``
    and ``world_splits``, or None) was made on the store ``data`` (``--data``). Returns the
    ``world_check`` record for the output; raises ``WorldMismatchError`` naming both."""
    current = current if current is not None else world_record(data)
    if not recorded or not recorded.get(FIELD):
        return _unrecorded(file, f"used with --data {data}")
    if same_world(recorded, current):
        return {"status": "match", FIELD: current[FIELD]}
    message = (f"{file} was made on world {recorded[FIELD]} but --data {data} is world {current[FIELD]}: "
               "they come from different worlds")
    if not allow_mismatch:
        raise WorldMismatchError(message + "; make it again on --data, or pass the matching --data")
    print(f"warning: {message} (--allow-mismatch)", file=sys.stderr)
    return {"status": "mismatch allowed", "file": str(file), "file_fingerprint": recorded[FIELD],
            "data": str(data), "data_fingerprint": current[FIELD]}


def check_same_records(records: dict, what: str = "world", field: str = FIELD, allow_mismatch: bool = False) -> dict:
    """Check that every file of ``records`` ({file: record or None}) was made on one world (or,
    with ``field`` another key such as ``pairs_fingerprint``, one pairs set: ``what`` names it).
    Returns the check record for the output; the first pair of files that differ is the error."""
    unrecorded = [str(f) for f, r in records.items() if not r or not r.get(field)]
    recorded = [(f, r) for f, r in records.items() if r and r.get(field)]
    for file, rec in recorded[1:]:
        first, first_rec = recorded[0]
        same = same_world(first_rec, rec) if field == FIELD else first_rec[field] == rec[field]
        if same:
            continue
        message = (f"{first} was made on {what} {first_rec[field]} but {file} on {what} {rec[field]}: "
                   f"they come from different {what}s")
        if not allow_mismatch:
            raise WorldMismatchError(message + "; compare files made on one " + what + ", or pass --allow-mismatch")
        print(f"warning: {message} (--allow-mismatch)", file=sys.stderr)
        return {"status": "mismatch allowed", "fingerprints": {str(f): r[field] for f, r in recorded}, "unrecorded": unrecorded}
    if unrecorded:
        warning = (f"{', '.join(unrecorded)}: no {field} recorded (written before fingerprints): compared unchecked; "
                   "regenerate them to have them checked")
        print(f"warning: {warning}", file=sys.stderr)
        return {"status": "unrecorded", "warning": warning, "unrecorded": unrecorded}
    return {"status": "match", field: recorded[0][1][field] if recorded else None}
