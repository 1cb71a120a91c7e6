import dataclasses

import numpy as np
import pytest
from sample_factory import make_sample

from causalvad.data.batch import collate
from causalvad.data.sample import DrivingSample
from causalvad.data.store import StoreError, StoreWriter, list_splits, open_store


def _write(root, shards=3, per_shard=4, images=False):
    writer = StoreWriter(root, "train", {"seed": 1}, num_shards=shards)
    samples = [make_sample(i, n_boxes=i % 4, images=images) for i in range(shards * per_shard)]
    for s in range(shards):
        writer.write_shard(s, samples[s * per_shard:(s + 1) * per_shard])
    writer.finish()
    return samples


def _same(a, b):
    """Every field of the sample contract, whatever fields it gains later."""
    for f in dataclasses.fields(DrivingSample):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert (x is None) == (y is None), f.name
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f.name
        elif x is not None:
            assert type(x) is type(y) and x == y, f.name


def test_round_trip_keeps_every_field_and_order(tmp_path):
    samples = _write(tmp_path, images=True)
    store = open_store(tmp_path, "train")
    assert len(store) == len(samples) and list_splits(tmp_path) == ["train"]
    for a, b in zip(samples, store):
        _same(a, b)
    _same(samples[-1], store[-1])
    assert store.manifest["num_samples"] == 12


def test_same_samples_give_byte_identical_shards(tmp_path):
    _write(tmp_path / "a")
    _write(tmp_path / "b")
    a = (tmp_path / "a/train/shard-00001.npz").read_bytes()
    assert a == (tmp_path / "b/train/shard-00001.npz").read_bytes()


def test_interrupted_writer_resumes_and_incomplete_split_refuses_to_open(tmp_path):
    samples = [make_sample(i) for i in range(6)]
    writer = StoreWriter(tmp_path, "train", {"seed": 1}, num_shards=3)
    writer.write_shard(0, samples[:2])
    with pytest.raises(StoreError, match="incomplete"):
        open_store(tmp_path, "train")
    resumed = StoreWriter(tmp_path, "train", {"seed": 1}, num_shards=3)
    assert resumed.has_shard(0) and not resumed.has_shard(1)
    with pytest.raises(StoreError, match="never written"):
        resumed.finish()
    resumed.write_shard(1, samples[2:4])
    resumed.write_shard(2, samples[4:])
    resumed.finish()
    assert [s.token for s in open_store(tmp_path, "train")] == [s.token for s in samples]
    with pytest.raises(StoreError, match="another config"):
        StoreWriter(tmp_path, "train", {"seed": 2}, num_shards=3)


@pytest.mark.parametrize("damage", ["missing", "truncated", "altered"])
def test_damaged_shard_is_named(tmp_path, damage):
    _write(tmp_path)
    shard = tmp_path / "train/shard-00001.npz"
    data = shard.read_bytes()
    if damage == "missing":
        shard.unlink()
    elif damage == "truncated":
        shard.write_bytes(data[: len(data) // 2])
    else:
        shard.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    with pytest.raises(StoreError, match="shard-00001.npz"):
        open_store(tmp_path, "train")


def test_unknown_split_and_bad_manifest(tmp_path):
    _write(tmp_path)
    with pytest.raises(StoreError, match="no split 'val'.*train"):
        open_store(tmp_path, "val")
    (tmp_path / "train/manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="manifest.json"):
        open_store(tmp_path, "train")


def test_writer_rejects_invalid_samples(tmp_path):
    bad = make_sample(0)
    bad.ego_future[2, 0] = np.nan
    writer = StoreWriter(tmp_path, "train", {}, num_shards=1)
    with pytest.raises(ValueError, match="ego_future.*NaN"):
        writer.write_shard(0, [bad])


def test_collate_pads_sets_and_separates_targets():
    batch = collate([make_sample(0, n_boxes=0, n_map=1), make_sample(1, n_boxes=3, n_map=2)])
    assert batch.targets.boxes.shape == (2, 3, 7)
    assert batch.targets.box_mask.tolist() == [[False] * 3, [True] * 3]
    assert batch.targets.labels[0].tolist() == [-1, -1, -1]
    assert batch.targets.map_mask.sum().item() == 3
    assert batch.inputs.raster.shape == (2, 3, 100, 100)
    assert not hasattr(batch.inputs, "ego_future")


def test_tokens_and_align_read_only_the_token_arrays(tmp_path, monkeypatch):
    """Listing a split's tokens (Store.tokens) and aligning predictions to them (evaluate.align)
    decode no sample: only the predicted ones are decoded, and only by align's return."""
    import causalvad.data.store as store_module
    from causalvad.eval.evaluate import align

    samples = _write(tmp_path)  # 3 shards of 4
    store = open_store(tmp_path, "train")
    decoded = []
    real_unpack = store_module._unpack

    def counting_unpack(arrays):
        decoded.append(str(arrays["token"][0]))
        return real_unpack(arrays)

    monkeypatch.setattr(store_module, "_unpack", counting_unpack)
    assert store.tokens().tolist() == [s.token for s in samples] and decoded == []
    assert store.tokens() is store.tokens()  # cached
    # predictions of two frames of the last shard: align reads every token, decodes that shard only
    preds = {"token": np.array([samples[10].token, samples[9].token]), "plan": np.zeros((2, 6, 2))}
    aligned, order, _ = align(preds, store, allow_partial=True)
    assert order.tolist() == [10, 9] and [s.token for s in aligned] == [samples[10].token, samples[9].token]
    assert decoded == [samples[8].token]
    with pytest.raises(ValueError, match="covers 2 of the 12 frames"):
        align(preds, store, allow_partial=False)
    with pytest.raises(ValueError, match="not in split"):
        align(preds, store, limit=4)  # the first 4 frames only
