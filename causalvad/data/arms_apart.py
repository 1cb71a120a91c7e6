"""A pairs split read with every arm a scene of its own; what every reader of a pairs folder opens."""

from __future__ import annotations

import numpy as np

from causalvad.data.store import open_store


class ArmsApart:
    """A pairs split read with every arm a scene of its own (``open_pair_split``): the arms of a
    pair are two draws of one instant, never one frame after the other, so a temporal planner
    (VAD's camera encoder, ``model.raster_temporal``) must start each afresh. Folders drawn
    before generator /3 gave both arms one scene name, which made the intervened arm read the
    factual arm's BEV as its previous frame."""

    def __init__(self, store):
        self.store = store
        self.root, self.split = store.root, store.split

    def __len__(self) -> int:
        return len(self.store)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        sample = self.store[index]
        return sample.replace(scene=sample.token)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def tokens(self) -> np.ndarray:
        return self.store.tokens()

    def frame_index(self) -> tuple[np.ndarray, np.ndarray]:
        return self.store.tokens().astype(np.str_), self.store.frame_index()[1]

    def scene_starts(self) -> np.ndarray:
        return np.ones(len(self.store), dtype=bool)

    def __getattr__(self, name):  # manifest, shard_of, ...: the store's own
        return getattr(self.store, name)


def open_pair_split(pairs_dir, name: str) -> ArmsApart:
    """The store of intervention ``name`` of ``pairs_dir`` (``causalvad interventions``), every arm a
    scene of its own (``ArmsApart``)."""
    return ArmsApart(open_store(pairs_dir, name))
