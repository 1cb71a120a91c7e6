"""Torch access to a store split: a map-style Dataset and the loader used by training."""

from __future__ import annotations

from torch.utils.data import DataLoader, Dataset, DistributedSampler

from causalvad.data.batch import Batch, collate
from causalvad.data.store import Store, frame_count, open_store


class StoreDataset(Dataset):
    def __init__(self, store: Store, limit: int = 0):
        self.store = store
        self.length = frame_count(store, limit)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int):
        return self.store[index]


def train_loader(store: Store, batch_size: int, seed: int, rank: int = 0, world_size: int = 1) -> tuple[DataLoader, DistributedSampler]:
    """Shuffled, drop-last batches; the order depends only on (seed, epoch), so resume is exact.

    DistributedSampler is used in a single process too (num_replicas=1) to keep one code path.
    """
    dataset = StoreDataset(store)
    if len(dataset) < batch_size * world_size:
        raise ValueError(f"split {store.split!r} of {store.root} has {len(dataset)} samples, fewer than one batch of {batch_size} x {world_size} processes")
    sampler = DistributedSampler(dataset, num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True)
    loader = DataLoader(dataset, batch_size=batch_size, sampler=sampler, collate_fn=collate, drop_last=True, num_workers=0)
    return loader, sampler


def sequential_batches(store: Store, batch_size: int, limit: int = 0):
    """Batches in store order with ``scene_start`` set, for inference (temporal models)."""
    starts = store.scene_starts()
    n = frame_count(store, limit)
    for begin in range(0, n, batch_size):
        end = min(n, begin + batch_size)
        yield collate([store[i] for i in range(begin, end)], scene_start=starts[begin:end].tolist())


__all__ = ["StoreDataset", "train_loader", "sequential_batches", "open_store", "Batch"]
