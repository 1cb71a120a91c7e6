"""Stage 1 of CausalVAD: build the confounder dictionary from a trained baseline.

``build_dictionary(model, batches, cfg, work_dir, checkpoint_hash)``: collect the object, map
and agent queries in one forward pass (``collect.collect_queries``), cluster each set
separately into k_o, k_m, k_a prototypes (``cluster.cluster``), and return the
``ConfounderDictionary`` (save it with ``.save(path)``).
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch
from torch import nn

from causalvad.scis.cluster import cluster
from causalvad.scis.collect import SETS, collect_queries
from causalvad.scis.config import SCISConfig
from causalvad.scis.dictionary import ConfounderDictionary


def build_dictionary(model: nn.Module, batches, cfg: SCISConfig, work_dir: str | os.PathLike,
                     checkpoint_hash: str, progress: bool = True) -> ConfounderDictionary:
    started = time.perf_counter()
    collected = collect_queries(model, batches, cfg, work_dir, progress=progress)
    collected_s = time.perf_counter() - started
    centres = {}
    try:
        for name, k in zip(SETS, cfg.k):
            centres[name] = cluster(getattr(collected, name), k, cfg.algorithm, cfg.seed, cfg.backend,
                                    cfg=cfg, name=f"{name} queries", progress=progress)
    finally:
        if not cfg.keep_embeddings:
            collected.remove_files()
    counts = dict(collected.counts)
    counts.update(collect_seconds=round(collected_s, 3), cluster_seconds=round(time.perf_counter() - started - collected_s, 3))
    collection = {"collect": cfg.collect, "sites": {"objects": "detection_logits", "map": "map_logits",
                                                    "agents": "agents_before_planning"}}
    if cfg.collect == "confident":
        collection.update(object_threshold=cfg.object_threshold, map_threshold=cfg.map_threshold,
                          agent_threshold=cfg.agent_threshold, confidence="max_c sigmoid(logit)")
    if cfg.collect == "matched":
        collection.update(matching="Hungarian, last decoder layer, the model's loss cost weights; agents by their object query")
    if cfg.keep_embeddings:
        collection["embeddings"] = collected.paths
    return ConfounderDictionary(
        Z_o=torch.from_numpy(np.ascontiguousarray(centres["objects"])),
        Z_m=torch.from_numpy(np.ascontiguousarray(centres["map"])),
        Z_a=torch.from_numpy(np.ascontiguousarray(centres["agents"])),
        algorithm=cfg.algorithm, seed=cfg.seed, checkpoint_hash=checkpoint_hash, backend=cfg.backend,
        collection=collection, counts=counts,
    )
