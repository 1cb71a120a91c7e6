"""VAD's temporal training queue: the previous BEV a temporal model trains with.

VAD (hustvl/VAD, ``VAD.obtain_history_bev`` and ``forward_train``; ``queue_length=3`` for
VAD-tiny) trains each frame with a previous BEV built on the fly: the queue's earlier frames run
through the BEV encoder only, with the whole model in eval mode and without gradients, oldest
first (the oldest with no previous BEV), each feeding its BEV to the next; the newest history
BEV is the training frame's ``prev_bev``. Here, with L = ``train.queue_length``:

* the history of store index i is the up to L-1 frames just before it *in its scene*, in store
  order (the order inference chains in, ``engine/inference.predict``): i-L+1 .. i-1, cut at the
  scene start. A scene's first frame has none and trains with no previous BEV (as inference runs
  it); its second frame has one, and so on. ``history_table`` builds this from the scene ids and
  timestamps alone (``Store.frame_index`` reads only those two arrays of each shard).
* the history pass runs per queue position over the samples that have a frame there (a batch
  mixes history lengths); each history frame gets the sample's BEV from the position before, or
  none when it is the sample's oldest. A sample without a previous BEV carries a zero row and
  ``scene_start=True``, which both BEV encoders treat exactly as ``prev_bev=None``
  (a ``torch.where``). ``ego_dropout`` drops a sample's ego status in its history frames too, so
  the previous BEV cannot carry the speed the current frame was denied.
* the training frame's ``Inputs.scene_start`` becomes "has no history", and its forward (with
  gradient, train mode) gets the chained BEV, ego-motion aligned inside the encoder by the
  current frame's ``can_bus``, as at inference.

Equivalence with inference: for a frame at most L-1 frames after its scene start, the queue
holds its whole scene history, so the previous BEV (and so the forward) is the one
frame-by-frame inference builds. Later frames see a history truncated to L-1 frames, whose
oldest starts without a previous BEV, while inference chains from the scene start: VAD's
train/test gap, kept. Where VAD differs, and we do not follow it: VAD's dataset
(``prepare_train_data``) draws the L-1 history frames at random from the L frames before the
current one (a temporal augmentation) and, at a scene start, pads the queue with copies of the
current frame (zero ego motion) instead of giving no previous BEV.

A model whose ``temporal`` is False (the raster encoder without ``raster_temporal``), or
``queue_length`` 1, makes the queue inert: no history is read, nothing is computed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from causalvad.data.batch import Inputs, collate
from causalvad.engine.ego_dropout import drop_ego_status


def frame_index(store) -> tuple[np.ndarray, np.ndarray]:
    """(scene (N,) str, timestamp (N,) float64) of a store, without decoding its shards where the
    store can say (``Store.frame_index``); any other sequence of samples is read sample by sample."""
    if hasattr(store, "frame_index"):
        return store.frame_index()
    samples = list(store)
    return (np.array([s.scene for s in samples], dtype=np.str_), np.array([s.timestamp for s in samples], dtype=np.float64))


def history_table(scenes: np.ndarray, queue_length: int, timestamps: np.ndarray | None = None) -> np.ndarray:
    """(N, queue_length-1) int64: row i holds the store indices of frame i's history, oldest first
    and right-aligned (the last column is i-1), -1 where its scene has no such frame.

    A scene is a run of equal consecutive ``scenes`` entries (a store keeps scenes consecutive).
    ``timestamps``, when given, must not decrease within a scene: the queue and inference both
    take store order for time order, and a store that breaks it is named instead of trained on."""
    scenes = np.asarray(scenes)
    n, h = len(scenes), max(0, int(queue_length) - 1)
    if n == 0:
        return np.zeros((0, h), dtype=np.int64)
    starts = np.concatenate([[True], scenes[1:] != scenes[:-1]])
    if timestamps is not None:
        back = np.nonzero(~starts[1:] & (np.diff(np.asarray(timestamps, dtype=np.float64)) < 0))[0]
        if len(back):
            i = int(back[0]) + 1
            raise ValueError(f"store frames {i - 1} and {i} of scene {scenes[i]!r} go back in time "
                             f"({timestamps[i - 1]} s then {timestamps[i]} s): a scene's frames must be in time order")
    index = np.arange(n)
    position = index - np.maximum.accumulate(np.where(starts, index, 0))  # frames before i in its scene
    back_by = np.arange(h, 0, -1)  # column k holds frame i - (h - k)
    return np.where(back_by[None, :] <= position[:, None], index[:, None] - back_by[None, :], -1).astype(np.int64)


class TemporalQueue:
    """The queue over one store split. ``prepare`` turns a batch of that split's indices into
    (Inputs with scene_start = "no history", previous BEV (B,H*W,D) or None)."""

    def __init__(self, store, queue_length: int, model):
        self.store, self.queue_length = store, int(queue_length)
        self.active = self.queue_length > 1 and bool(getattr(model, "temporal", False))
        self.history = None
        if self.active:
            scenes, timestamps = frame_index(store)
            self.history = history_table(scenes, self.queue_length, timestamps)

    def prepare(self, model, indices: Sequence[int], inputs: Inputs, device=None,
                dropped: torch.Tensor | None = None) -> tuple[Inputs, torch.Tensor | None]:
        """``inputs`` are the frames ``indices`` (in that order); ``dropped`` (B,) bool the samples
        whose ego status ``ego_dropout`` zeroed; ``model`` the bare VAD (not a DDP wrapper)."""
        if not self.active:
            return inputs, None
        history = self.history[np.asarray(list(indices), dtype=np.int64)]
        has = history[:, -1] >= 0
        inputs = inputs.replace(scene_start=torch.from_numpy(~has).to(inputs.scene_start.device))
        if not has.any():
            return inputs, None
        return inputs, self.history_bev(model, history, device if device is not None else inputs.command.device, dropped)

    @torch.no_grad()
    def history_bev(self, model, history: np.ndarray, device, dropped: torch.Tensor | None = None) -> torch.Tensor:
        """(B,H*W,D): each row's newest history BEV, chained oldest to newest in eval mode without
        gradient; a row with no history is zeros (its frame's scene_start must be True)."""
        from causalvad.model.vad import check_inputs  # heavy: scipy

        modes = [(m, m.training) for m in model.modules()]
        model.eval()
        prev = None
        try:
            for k in range(history.shape[1]):
                rows = np.nonzero(history[:, k] >= 0)[0]
                if len(rows) == 0:
                    continue
                first = history[rows, k - 1] < 0 if k > 0 else np.ones(len(rows), dtype=bool)
                inputs = collate([self.store[int(j)] for j in history[rows, k]], scene_start=first.tolist()).inputs.to(device)
                if dropped is not None:
                    inputs = drop_ego_status(inputs, dropped[torch.from_numpy(rows).to(dropped.device)])
                check_inputs(inputs, model.cfg)
                bev = model.encode_bev(inputs, None if prev is None or first.all() else prev[torch.from_numpy(rows).to(prev.device)])
                if prev is None:
                    prev = bev.new_zeros(len(history), *bev.shape[1:])
                prev[torch.from_numpy(rows).to(prev.device)] = bev
        finally:
            for module, mode in modes:
                module.training = mode
        return prev


__all__ = ["TemporalQueue", "history_table", "frame_index"]
