"""Hand-made paired-intervention stores for the audit tests (the schema of `causalvad interventions`)."""

from __future__ import annotations

import json

import numpy as np

from causalvad.data.store import StoreWriter


def tag(sample, pair_id: int, arm: str, name: str, kind: str, **extra):
    """``sample`` with the pair fields in its context (and ``extra`` context flags)."""
    ctx = {**(sample.context or {}), "pair_id": pair_id, "arm": arm, "intervention": name,
           "intervention_kind": kind, "expert_response": 0.0, **extra}
    return sample.replace(token=f"{name}-{pair_id}-{arm}", context=ctx)


def braking(sample, factor: float = 0.5):
    """The same frame with the expert slowing: every future position scaled towards the ego."""
    return sample.replace(ego_future=sample.ego_future * factor)


def with_crosswalk(sample):
    """The same frame with a crosswalk painted across the road ahead; the expert's future unchanged."""
    line = np.stack([np.linspace(-5, 5, 20), np.full(20, 12.0)], axis=1)
    return sample.replace(map_polylines=np.concatenate([sample.map_polylines, line[None]]),
                          map_labels=np.concatenate([sample.map_labels, [1]]).astype(np.int64))


def write_pair_store(root, interventions: dict, index: bool = True) -> dict:
    """``interventions``: {name: (kind, [(factual, intervened), ...])}; arms are stored next to each
    other, factual first. Writes ROOT/NAME splits and (with ``index``) ROOT/pairs.json."""
    table = {}
    for name, (kind, pairs) in interventions.items():
        samples = []
        for pid, (factual, intervened) in enumerate(pairs):
            resp = float(np.linalg.norm(intervened.ego_future - factual.ego_future, axis=-1).mean())
            samples += [tag(factual, pid, "factual", name, kind, expert_response=resp),
                        tag(intervened, pid, "intervened", name, kind, expert_response=resp)]
        writer = StoreWriter(root, name, {"test": "pairs"}, num_shards=1)
        writer.write_shard(0, samples)
        writer.finish()
        table[name] = {"kind": kind, "pairs": len(pairs), "dropped": {}}
    if index:
        (root / "pairs.json").write_text(json.dumps({"interventions": table}))
    return table


def smoke_world_and_run(root):
    """(world, run): a smoke world whose scenes are 3-4 frames long (so frames can be swapped across
    scenes) and a VAD trained on it for 2 steps; a few seconds on 2 cores."""
    from causalvad.config import apply_overrides
    from causalvad.engine.run_config import run_preset
    from causalvad.engine.train import train
    from causalvad.world.config import world_preset
    from causalvad.world.generate import generate_world

    world, run = root / "world", root / "run"
    cfg = apply_overrides(world_preset("smoke"), ["sensors=[raster]", "min_frames=3", "max_frames=4",
                                                  "num_train=16", "num_val=12", "num_cf=6"])
    generate_world(world, cfg, progress=False, workers=1)
    train(run_preset("smoke", ["train.threads=1", "train.max_steps=2"]), world, run, progress=False)
    return world, run
