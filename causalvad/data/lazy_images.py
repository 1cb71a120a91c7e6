"""Camera images read lazily from their files: a converted nuScenes split references the JPEGs
(``images.json`` beside its manifest) instead of holding their pixels in the shards.

Imports nothing from the store, so ``data/store.open_store`` can return a ``LazyImageStore``
without an import circle.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from causalvad.data.nuscenes_layout import NuScenesDataError

LAZY_IMAGE_INDEX = "images.json"  # beside a split's manifest: token -> the six image paths


def load_image(path: str, size: tuple = ()) -> np.ndarray:
    """(3,H,W) uint8 of an image file, resized (bilinear) to ``size`` = (H, W) when given."""
    from PIL import Image  # heavy: Pillow

    if not Path(path).exists():
        raise NuScenesDataError(f"camera image not found: {path} (the nuScenes 'samples' blobs belong under the dataroot)")
    with Image.open(path) as image:
        image = image.convert("RGB")
        if size:
            image = image.resize((int(size[1]), int(size[0])), Image.BILINEAR)
        return np.asarray(image, dtype=np.uint8).transpose(2, 0, 1).copy()


class LazyImageStore(Sequence):
    """A converted split whose camera images are read from the nuScenes JPEGs on access.

    A drop-in for ``causalvad.data.store.Store``: everything but item access (root, split,
    manifest, scene_starts, ...) is the wrapped store's. ``store`` is an opened Store of the
    split, ``index_path`` its ``images.json``."""

    def __init__(self, store, index_path):
        self.store = store
        index_path = Path(index_path)
        if not index_path.exists():
            raise FileNotFoundError(f"{index_path}: no image index; convert_nuscenes(images='lazy') writes it")
        index = json.loads(index_path.read_text())
        self.paths = index["paths"]
        self.image_size = tuple(index["image_size"])

    def __getattr__(self, name):
        if name == "store":  # not yet set (during unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.store, name)

    def __len__(self) -> int:
        return len(self.store)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        sample = self.store[i]
        paths = self.paths.get(sample.token)
        if paths is None:
            raise KeyError(f"images.json has no paths for sample {sample.token!r}")
        return sample.replace(images=np.stack([load_image(p, self.image_size) for p in paths]))
