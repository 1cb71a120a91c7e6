"""Collect the query embeddings the confounder dictionary is clustered from.

One forward pass of a trained model over an iterable of batches (``torch.no_grad``, eval mode,
a tqdm bar). Recorder modules are wrapped around three of the model's intervention sites and
see the queries exactly as they enter them:

  objects  object queries (B,Q,D) at ``detection_logits``   (the last decoder layer's)
  map      map element queries (B,M,D) at ``map_logits``
  agents   agent queries (B,Q,D) at ``agents_before_planning``

A recorder keeps the *last* call of each forward pass, so a model that called a site once per
decoder layer would still give the last layer's queries. The sites are restored afterwards,
even on error. Rows are buffered up to ``spill_rows`` per set and then appended to a raw
float32 file in ``work_dir`` (``objects.f32`` ...), so memory stays bounded at nuScenes scale
(28k samples x 300 queries x 256 dims = 8.6 GB for the object set alone); the result is a
read-only ``np.memmap`` per set.

With ``collect="confident"`` only confident queries are kept (see ``SCISConfig``): object and
agent queries by the object confidence max_c sigmoid(det_logit), map queries by the map
confidence, each against its threshold. With ``collect="matched"`` only the queries the
Hungarian matcher assigns to a ground-truth box or map element of the frame (the last decoder
layer, the model's own ``cfg.loss`` cost weights): the batches must carry targets.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from causalvad.jsonfile import write_json
from causalvad.model.box_code import encode_boxes
from causalvad.model.config import LossConfig
from causalvad.scis.config import SCISConfig

SETS = ("objects", "map", "agents")
RECORDED_SITES = {"objects": "detection_logits", "map": "map_logits", "agents": "agents_before_planning"}


class CollectionError(RuntimeError):
    pass


class EmbeddingSpill:
    """Append (n,D) float32 rows to ``<work_dir>/<name>.f32``, ``spill_rows`` at a time."""

    def __init__(self, work_dir: Path, name: str, dim: int, spill_rows: int):
        self.path = Path(work_dir) / f"{name}.f32"
        self.meta_path = Path(work_dir) / f"{name}.json"
        self.name, self.dim, self.spill_rows = name, int(dim), int(spill_rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self.rows = 0
        self.flushes = 0
        self.max_buffered_rows = 0

    def append(self, rows: np.ndarray) -> None:
        if rows.ndim != 2 or rows.shape[1] != self.dim:
            raise CollectionError(f"{self.name}: got query rows of shape {rows.shape}; expected (n, {self.dim})")
        if len(rows) == 0:
            return
        self._buffer.append(np.ascontiguousarray(rows, dtype=np.float32))
        self._buffered += len(rows)
        self.max_buffered_rows = max(self.max_buffered_rows, self._buffered)
        if self._buffered >= self.spill_rows:
            self.flush()

    def flush(self) -> None:
        for rows in self._buffer:
            rows.tofile(self._file)
        if self._buffer:
            self.flushes += 1
        self.rows += self._buffered
        self._buffer, self._buffered = [], 0
        self._file.flush()

    def close(self) -> np.ndarray:
        """Flush, close and return the rows as a read-only memmap (N,D) (an empty array if N=0)."""
        self.flush()
        self._file.close()
        write_json(self.meta_path, {"rows": self.rows, "dim": self.dim, "dtype": "float32"}, indent=None)
        if self.rows == 0:
            return np.empty((0, self.dim), dtype=np.float32)
        return np.memmap(self.path, dtype=np.float32, mode="r", shape=(self.rows, self.dim))

    def abort(self) -> None:
        if not self._file.closed:
            self._file.close()


@dataclass
class CollectedEmbeddings:
    """objects (N_o,D), map (N_m,D), agents (N_a,D) memmaps plus counts and the files behind them."""

    objects: np.ndarray
    map: np.ndarray
    agents: np.ndarray
    counts: dict = field(default_factory=dict)
    paths: dict = field(default_factory=dict)

    def remove_files(self) -> None:
        for name in SETS:
            setattr(self, name, np.empty((0, getattr(self, name).shape[1]), dtype=np.float32))
        for path in self.paths.values():
            for p in (Path(path), Path(path).with_suffix(".json")):
                if p.exists():
                    os.unlink(p)


class _LastCall:
    """What a recorder saw in the current forward pass (the last call wins)."""

    def __init__(self):
        self.queries: torch.Tensor | None = None
        self.logits: torch.Tensor | None = None
        self.calls = 0

    def reset(self):
        self.queries, self.logits, self.calls = None, None, 0


class LogitSiteRecorder(nn.Module):
    def __init__(self, inner: nn.Module, seen: _LastCall):
        super().__init__()
        self.inner, self.seen = inner, seen

    def forward(self, queries: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        self.seen.queries, self.seen.logits = queries.detach(), logits.detach()
        self.seen.calls += 1
        return self.inner(queries, logits)


class QuerySiteRecorder(nn.Module):
    def __init__(self, inner: nn.Module, seen: _LastCall):
        super().__init__()
        self.inner, self.seen = inner, seen

    def forward(self, queries: torch.Tensor) -> torch.Tensor:
        self.seen.queries = queries.detach()
        self.seen.calls += 1
        return self.inner(queries)


def _confidence(logits: torch.Tensor) -> torch.Tensor:
    """max over classes of sigmoid(logit): (B,N,C) -> (B,N)."""
    return torch.sigmoid(logits.float()).amax(dim=-1)


def _model_device(model: nn.Module) -> torch.device:
    for tensor in list(model.parameters()) + list(model.buffers()):
        return tensor.device
    return torch.device("cpu")


def _inputs_of(item):
    """Batches may be ``Batch`` (with ``.inputs``) or ``Inputs`` already."""
    return item.inputs if hasattr(item, "inputs") and hasattr(item, "targets") else item


def collect_queries(model: nn.Module, batches, cfg: SCISConfig, work_dir: str | os.PathLike,
                    progress: bool = True) -> CollectedEmbeddings:
    """One no-grad forward pass over ``batches``; returns the spilled object, map and agent queries."""
    embed_dim = int(model.embed_dim)
    sites = model.sites
    work_dir = Path(work_dir)
    seen = {name: _LastCall() for name in SETS}
    originals = {RECORDED_SITES[name]: sites.get(RECORDED_SITES[name]) for name in SETS}
    spills = {name: EmbeddingSpill(work_dir, name, embed_dim, cfg.spill_rows) for name in SETS}
    counts = {"samples": 0, "batches": 0, **{f"{name}_seen": 0 for name in SETS}, **{f"{name}_kept": 0 for name in SETS}}
    was_training = model.training
    device = _model_device(model)
    try:
        sites.set("detection_logits", LogitSiteRecorder(originals["detection_logits"], seen["objects"]))
        sites.set("map_logits", LogitSiteRecorder(originals["map_logits"], seen["map"]))
        sites.set("agents_before_planning", QuerySiteRecorder(originals["agents_before_planning"], seen["agents"]))
        model.eval()
        total = len(batches) if hasattr(batches, "__len__") else None
        with torch.no_grad():
            for item in tqdm(batches, total=total, desc="collect queries", unit="batch", disable=not progress):
                for s in seen.values():
                    s.reset()
                inputs = _inputs_of(item).to(device)
                outputs = model(inputs)
                for name in SETS:
                    if seen[name].queries is None:
                        raise CollectionError(
                            f"the model's forward pass never called site {RECORDED_SITES[name]!r}; "
                            f"the {name} queries cannot be collected"
                        )
                keep = _matched_masks(model, outputs, item, seen) if cfg.collect == "matched" else _keep_masks(seen, cfg)
                batch_size = seen["objects"].queries.shape[0]
                counts["samples"] += batch_size
                counts["batches"] += 1
                for name in SETS:
                    queries = seen[name].queries
                    if queries.shape[-1] != embed_dim:
                        raise CollectionError(
                            f"site {RECORDED_SITES[name]!r} got queries of width {queries.shape[-1]}; "
                            f"model.embed_dim is {embed_dim}"
                        )
                    flat = queries.reshape(-1, embed_dim)
                    counts[f"{name}_seen"] += len(flat)
                    if keep[name] is not None:
                        flat = flat[keep[name].reshape(-1)]
                    counts[f"{name}_kept"] += len(flat)
                    spills[name].append(flat.float().cpu().numpy())
        arrays = {name: spills[name].close() for name in SETS}
    except BaseException:
        for spill in spills.values():
            spill.abort()
        raise
    finally:
        for site_name, module in originals.items():
            sites.set(site_name, module)
        model.train(was_training)
    counts["spill_flushes"] = {name: spills[name].flushes for name in SETS}
    counts["max_buffered_rows"] = {name: spills[name].max_buffered_rows for name in SETS}
    return CollectedEmbeddings(**arrays, counts=counts, paths={name: str(spills[name].path) for name in SETS})


def _matched_masks(model: nn.Module, outputs, item, seen: dict) -> dict:
    """Boolean (B,N) masks of the queries the Hungarian matcher assigns to ground truth: object
    and agent queries by the detection matching, map queries by the map matching, each on the
    last decoder layer with the model's loss cost weights (``model.losses`` match the same way)."""
    from causalvad.model.losses import map_targets  # heavy: scipy
    from causalvad.model.matching import match_detection, match_map  # heavy: scipy

    targets = getattr(item, "targets", None)
    if targets is None:
        raise CollectionError("scis.collect=matched keeps the queries matched to ground truth, but the batches carry "
                              "no targets (give Batch objects of a labelled split, e.g. train); use scis.collect=all")
    for name in ("det_logits", "det_boxes", "map_logits", "map_points"):
        if not hasattr(outputs, name):
            raise CollectionError(f"scis.collect=matched needs the model's outputs {name!r}; this model gives "
                                  f"{type(outputs).__name__}; use scis.collect=all or confident")
    loss_cfg = getattr(getattr(model, "cfg", None), "loss", None) or LossConfig()
    targets = targets.to("cpu")
    det_logits, det_boxes = outputs.det_logits[-1].float().cpu(), outputs.det_boxes[-1].float().cpu()
    map_logits, map_points = outputs.map_logits[-1].float().cpu(), outputs.map_points[-1].float().cpu()
    objects = torch.zeros(det_logits.shape[:2], dtype=torch.bool)
    map_keep = torch.zeros(map_logits.shape[:2], dtype=torch.bool)
    for i, (labels_m, orders, valid) in enumerate(map_targets(targets)):
        box_valid = targets.box_mask[i]
        gt_code = encode_boxes(targets.boxes[i][box_valid], targets.velocities[i][box_valid])
        rows, _ = match_detection(det_logits[i], det_boxes[i], targets.labels[i][box_valid], gt_code,
                                  loss_cfg.det_match_cls, loss_cfg.det_match_box, loss_cfg.focal_alpha, loss_cfg.focal_gamma)
        objects[i, rows.long()] = True
        rows, _, _ = match_map(map_logits[i], map_points[i], labels_m, orders, valid, loss_cfg.map_match_cls,
                               loss_cfg.map_match_pts, loss_cfg.focal_alpha, loss_cfg.focal_gamma)
        map_keep[i, rows.long()] = True
    agents = seen["agents"].queries
    if agents.shape[:2] != objects.shape or seen["objects"].queries.shape[:2] != objects.shape:
        raise CollectionError(
            f"scis.collect=matched keeps object and agent queries by the detection matching, but the model gave "
            f"{tuple(seen['objects'].queries.shape[:2])} object and {tuple(agents.shape[:2])} agent queries for "
            f"{tuple(objects.shape)} detections; use scis.collect=all"
        )
    device = seen["objects"].queries.device
    return {"objects": objects.to(device), "map": map_keep.to(device), "agents": objects.to(device)}


def _keep_masks(seen: dict, cfg: SCISConfig) -> dict:
    """Boolean (B,N) masks of the queries to keep per set, or None for all."""
    if cfg.collect == "all":
        return {name: None for name in SETS}
    object_confidence = _confidence(seen["objects"].logits)
    agents = seen["agents"].queries
    if agents.shape[:2] != object_confidence.shape:
        raise CollectionError(
            f"scis.collect=confident keeps agent queries by the confidence of the object query of the same "
            f"index, but the model gave {tuple(agents.shape[:2])} agent queries for "
            f"{tuple(object_confidence.shape)} object queries; use scis.collect=all"
        )
    return {
        "objects": object_confidence >= cfg.object_threshold,
        "map": _confidence(seen["map"].logits) >= cfg.map_threshold,
        "agents": object_confidence >= cfg.agent_threshold,
    }
