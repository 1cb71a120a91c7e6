"""Which world a pairs folder was drawn from, and the check where it meets ``--data``.

A pairs folder is drawn from the SCM of a world store (``causalvad interventions --data W``), so
its pairs.json records that store's ``world_fingerprint`` and ``world_splits``
(``data/fingerprint.py``) besides ``world_config``, and its own ``pairs_fingerprint`` (the
fingerprint of the pairs folder as a store: every intervention split's meta and shard hashes).
``audit`` and ``agent-use`` call ``check_pairs_world`` before any work; ``audit-compare`` compares
the ``pairs_fingerprint`` AUDIT.json records.

A pairs.json written before fingerprints still names its ``world_config``: that is compared with
``--data``'s (a different config is the same error), and the check is recorded as unrecorded.

Imports: the store and its fingerprints (data/), the pairs folder (this floor) and the base floor.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from causalvad.config import to_dict
from causalvad.data.fingerprint import FIELD, PAIRS_FIELD, WorldMismatchError, check_same_world, record_of, world_fingerprint, world_record
from causalvad.world.pairs_store import read_world_config


def _summary(pairs_dir) -> dict:
    index = Path(pairs_dir) / "pairs.json"
    try:
        summary = json.loads(index.read_text()) if index.is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{index}: not JSON, so not a pairs.json ({e}); rerun `causalvad interventions`") from None
    return summary if isinstance(summary, dict) else {}


def pairs_record(pairs_dir) -> dict:
    """What AUDIT.json records about ``pairs_dir``: its own ``pairs_fingerprint`` (computed from
    its manifests now) and the ``world_fingerprint`` / ``world_splits`` of the world it came from
    (None where its pairs.json predates fingerprints)."""
    source = record_of(_summary(pairs_dir)) or {}
    return {PAIRS_FIELD: world_fingerprint(pairs_dir), "pairs_world_fingerprint": source.get(FIELD),
            "pairs_world_splits": source.get("world_splits")}


def check_pairs_world(pairs_dir, data) -> dict:
    """Check that the pairs folder ``pairs_dir`` was drawn from the world store ``data``; returns
    the ``world_check`` record for the output. Raises ``WorldMismatchError`` naming both."""
    index = Path(pairs_dir) / "pairs.json"
    summary = _summary(pairs_dir)
    recorded = record_of(summary)
    if recorded is not None:
        return check_same_world(recorded, index, data)
    check = check_same_world(None, index, data)
    if isinstance(summary.get("world_config"), dict):
        current = to_dict(read_world_config(data))
        if summary["world_config"] != current:
            differ = sorted(k for k in set(current) | set(summary["world_config"])
                            if current.get(k) != summary["world_config"].get(k))
            raise WorldMismatchError(f"{index}: field 'world_config' differs from the world config of --data {data} "
                                     f"(in {', '.join(differ[:6])}): the pairs were drawn from another world "
                                     f"(world {world_record(data)[FIELD]} is --data's); draw them again with "
                                     f"`causalvad interventions --data {data}`")
        check["world_config"] = "matches --data"
        print(f"warning: {index}: its world_config matches --data {data}", file=sys.stderr)
    return check
