"""Model selection without touching a scored split: a held-out slice of train.

The checkpoint protocol (``TrainConfig.select_on``, README "Checkpoints"):

  none           the run writes ``last.pt`` only; every command scores it (VAD reports the
                 final epoch). The val pass still runs for the log and the curves.
  train_holdout  ``holdout_fraction`` of the train split's scenes is held out: whole scenes, so
                 that neighbouring frames of one drive never sit on both sides; drawn from
                 ``train.seed`` alone, so the same store and seed give the same slice. Those
                 frames never enter the training sampler; they are scored by plan L2 at every
                 val pass (and at the end), and the best score so far is ``selected.pt``, whose
                 state records ``selected_on = "train_holdout"`` and the held-out scenes.

Commands refuse to score a checkpoint on the split it was selected on
(``checkpoint.check_scorable``); with ``train_holdout`` that is only the train split itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from torch.utils.data import DistributedSampler

#: the checkpoint train_holdout writes (``checkpoint.SELECTED``)
SELECTED_NAME = "selected.pt"
#: the metric that chooses it (lower is better)
SELECTION_METRIC = "holdout/plan_l2"
_HOLDOUT_STREAM = 0x5E1EC7  # the holdout draw's own random stream, apart from every other use of the seed


def holdout_scenes(scenes: Sequence[str], fraction: float, seed: int) -> list[str]:
    """The held-out scenes (in store order): ``round(fraction * number of scenes)`` of them, at
    least one, leaving at least one to train on; a seeded permutation of the scene list."""
    unique = list(dict.fromkeys(scenes))
    if len(unique) < 2:
        raise ValueError(f"train.select_on=train_holdout holds whole scenes out of train, but the train split has "
                         f"{len(unique)} scene(s); it needs at least 2 (or use train.select_on=none)")
    count = min(len(unique) - 1, max(1, int(round(fraction * len(unique)))))
    rng = np.random.default_rng([int(seed), _HOLDOUT_STREAM])
    chosen = set(rng.permutation(len(unique))[:count].tolist())
    return [scene for i, scene in enumerate(unique) if i in chosen]


def split_by_scene(scenes: Sequence[str], held_out: Sequence[str]) -> tuple[list[int], list[int]]:
    """(train indices, holdout indices) of the frames, each in store order."""
    held = set(held_out)
    train_idx = [i for i, s in enumerate(scenes) if s not in held]
    hold_idx = [i for i, s in enumerate(scenes) if s in held]
    return train_idx, hold_idx


def scene_ids(store) -> list[str]:
    """The scene of every frame, in store order (from the shards' scene arrays where the store
    can read them alone, else by loading the samples)."""
    if hasattr(store, "frame_index"):
        return [str(s) for s in store.frame_index()[0]]
    return [s.scene for s in store]


class StoreSubset(Sequence):
    """Some frames of a store, in the given order: what ``sequential_batches`` needs of a store."""

    def __init__(self, store, indices: Sequence[int], split: str):
        self.store, self.indices, self.split = store, list(indices), split

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return self.store[self.indices[i]]

    def __iter__(self):
        for i in self.indices:
            yield self.store[i]

    def frame_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(scene, timestamp) of each frame of the subset (what the temporal queue reads)."""
        if hasattr(self.store, "frame_index"):
            scenes, stamps = self.store.frame_index()
            idx = np.asarray(self.indices, dtype=np.int64)
            return scenes[idx], stamps[idx]
        samples = list(self)
        return (np.array([s.scene for s in samples], dtype=np.str_), np.array([s.timestamp for s in samples], dtype=np.float64))

    def scene_starts(self) -> np.ndarray:
        scenes = self.frame_index()[0]
        return np.array([i == 0 or scenes[i] != scenes[i - 1] for i in range(len(scenes))], dtype=bool)


class IndexSampler(DistributedSampler):
    """``DistributedSampler`` over positions 0..len(indices)-1, yielding ``indices[position]``:
    the same (seed, epoch) order as before, restricted to the frames that train."""

    def __init__(self, indices: Sequence[int], **kwargs):
        self.frame_indices = list(indices)
        super().__init__(range(len(self.frame_indices)), **kwargs)

    def __iter__(self):
        return iter([self.frame_indices[i] for i in super().__iter__()])


class Selection:
    """Where ``select_on`` stands: the best holdout score and its step; a plain dict in every checkpoint."""

    def __init__(self, select_on: str, scenes: list[str] | None = None, fraction: float | None = None,
                 holdout_frames: int = 0):
        self.select_on, self.scenes, self.fraction, self.holdout_frames = select_on, scenes, fraction, holdout_frames
        self.best_score, self.best_step = math.inf, None

    def offer(self, score: float, step: int) -> bool:
        """True when ``score`` (lower is better) is the best so far: write ``selected.pt`` now."""
        if self.best_step is None or score < self.best_score:
            self.best_score, self.best_step = float(score), int(step)
            return True
        return False

    def record(self) -> dict:
        return {"select_on": self.select_on, "metric": SELECTION_METRIC if self.select_on != "none" else None,
                "checkpoint": SELECTED_NAME if self.select_on != "none" else None,
                "best_score": self.best_score if math.isfinite(self.best_score) else None, "best_step": self.best_step,
                "holdout_fraction": self.fraction, "holdout_frames": self.holdout_frames, "holdout_scenes": self.scenes}

    def restore(self, state: dict, path) -> None:
        """Continue from a checkpoint's record (an old checkpoint, with ``best_val`` only, selected
        nothing that counts now: its val choice is dropped)."""
        saved = state.get("selection") or {}
        if self.select_on != "none" and saved.get("holdout_scenes") is not None and saved["holdout_scenes"] != self.scenes:
            raise ValueError(f"{path}: the run held out scenes {saved['holdout_scenes'][:3]}... (field 'selection.holdout_scenes') "
                             f"but the train split now gives {(self.scenes or [])[:3]}...; the train split changed since the "
                             "run started: resume on the original store, or start a new run with another --out")
        if saved.get("select_on") == self.select_on and saved.get("best_step") is not None:
            self.best_score = float(saved["best_score"]) if saved.get("best_score") is not None else math.inf
            self.best_step = int(saved["best_step"])


def prepare_selection(train_cfg, train_store):
    """(training frame indices, holdout ``StoreSubset`` or None, ``Selection``) for a run."""
    if train_cfg.select_on == "none":
        return list(range(len(train_store))), None, Selection("none")
    scenes = scene_ids(train_store)
    held = holdout_scenes(scenes, train_cfg.holdout_fraction, train_cfg.seed)
    train_idx, hold_idx = split_by_scene(scenes, held)
    return train_idx, StoreSubset(train_store, hold_idx, "train_holdout"), \
        Selection(train_cfg.select_on, held, train_cfg.holdout_fraction, len(hold_idx))
