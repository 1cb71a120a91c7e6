"""Stage 1 from the command line: a trained baseline checkpoint + a store -> a dictionary file."""

from __future__ import annotations

import shutil
from pathlib import Path

from causalvad.config import apply_overrides
from causalvad.data.dataset import sequential_batches
from causalvad.data.fingerprint import world_fingerprint
from causalvad.data.store import open_store
from causalvad.engine.inference import load_trained
from causalvad.hashing import sha256_of_file
from causalvad.scis.build import build_dictionary


def build_dictionary_from_checkpoint(checkpoint, data_dir, out, overrides=(), batch_size: int = 8, progress: bool = True):
    """One forward pass of the baseline at ``checkpoint`` over ``data_dir``'s train split, then
    clustering per query type (``scis.*`` overrides choose k, algorithm, seed, collection);
    writes ``out`` and returns the ``ConfounderDictionary``."""
    model, cfg, state = load_trained(checkpoint)
    if cfg.scis.mode != "none":
        raise ValueError(f"checkpoint {state['path']} was trained with scis.mode={cfg.scis.mode}; "
                         "the dictionary is built from the VAD baseline (scis.mode=none)")
    scis_cfg = apply_overrides(cfg, list(overrides)).scis
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; expected a dictionary file path such as {out / 'dict.safetensors'}")
    work_dir = out.parent / f".{out.name}.collect"
    batches = sequential_batches(open_store(data_dir, "train"), batch_size)
    # what an interrupted build left behind: its collection folder and half-written temp files
    for stale in out.parent.glob(f".{out.name}.*.tmp"):
        stale.unlink(missing_ok=True)
    if work_dir.exists() and not scis_cfg.keep_embeddings:
        shutil.rmtree(work_dir)
    try:
        dictionary = build_dictionary(model, batches, scis_cfg, work_dir, checkpoint_hash=sha256_of_file(state["path"]), progress=progress)
        dictionary.world_fingerprint = world_fingerprint(data_dir)  # the store its queries were collected on
        dictionary.save(out)
    finally:
        if work_dir.exists() and not scis_cfg.keep_embeddings:
            shutil.rmtree(work_dir)
    return dictionary
