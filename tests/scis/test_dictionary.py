import json

import pytest
import torch

from causalvad.hashing import sha256_of_file
from causalvad.scis.dictionary import ConfounderDictionary, DictionaryError


def _dictionary(k=(10, 3, 6), D=16, hash_="abc123"):
    g = torch.Generator().manual_seed(0)
    return ConfounderDictionary(
        Z_o=torch.randn(k[0], D, generator=g), Z_m=torch.randn(k[1], D, generator=g), Z_a=torch.randn(k[2], D, generator=g),
        algorithm="kmeans++", seed=5, checkpoint_hash=hash_, backend="sklearn",
        collection={"collect": "confident", "object_threshold": 0.5}, counts={"samples": 12, "objects_kept": 40},
    )


def test_save_load_round_trip(tmp_path):
    original = _dictionary()
    path = original.save(tmp_path / "sub" / "dict.safetensors")
    loaded = ConfounderDictionary.load(path)
    for name in ("Z_o", "Z_m", "Z_a"):
        assert torch.equal(getattr(loaded, name), getattr(original, name))
    assert loaded.k == (10, 3, 6) and loaded.embed_dim == 16
    assert (loaded.algorithm, loaded.seed, loaded.checkpoint_hash, loaded.backend) == ("kmeans++", 5, "abc123", "sklearn")
    assert loaded.collection == original.collection and loaded.counts == original.counts
    assert loaded.path == str(path)
    assert [p.name for p in path.parent.iterdir()] == ["dict.safetensors"]  # no temp file left behind


@pytest.mark.parametrize("kwargs,field,needle", [
    ({"embed_dim": 32}, "embed_dim", "16 but the model's embedding width is 32"),
    ({"embed_dim": 16, "k": (5, 2, 3)}, "k", "[10, 3, 6] but [5, 2, 3]"),
    ({"embed_dim": 16, "checkpoint_hash": "ffff"}, "checkpoint_hash", "'abc123' but the checkpoint given hashes to 'ffff'"),
])
def test_mismatches_name_the_file_and_the_field(tmp_path, kwargs, field, needle):
    path = _dictionary().save(tmp_path / "d.safetensors")
    loaded = ConfounderDictionary.load(path)
    with pytest.raises(DictionaryError) as err:
        loaded.check_compatible(**kwargs)
    message = str(err.value)
    assert str(path) in message and f"field '{field}'" in message and needle in message


def test_a_matching_dictionary_passes_the_check(tmp_path):
    loaded = ConfounderDictionary.load(_dictionary().save(tmp_path / "d.safetensors"))
    loaded.check_compatible(16, k=(10, 3, 6), checkpoint_hash="abc123")


def test_corrupt_truncated_and_missing_files_are_clear_errors(tmp_path):
    path = _dictionary().save(tmp_path / "d.safetensors")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00\x01not a safetensors file at all" * 10)
    for bad in (truncated, garbage):
        with pytest.raises(DictionaryError, match="not a readable safetensors file") as err:
            ConfounderDictionary.load(bad)
        assert str(bad) in str(err.value)
    with pytest.raises(DictionaryError, match="does not exist"):
        ConfounderDictionary.load(tmp_path / "absent.safetensors")


def test_foreign_safetensors_and_bad_metadata_are_named(tmp_path):
    from safetensors.torch import save_file

    foreign = tmp_path / "weights.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(DictionaryError, match=r"lacks tensor\(s\) Z_o, Z_m, Z_a"):
        ConfounderDictionary.load(foreign)

    d = _dictionary()
    tensors = {n: getattr(d, n).contiguous() for n in ("Z_o", "Z_m", "Z_a")}
    meta = d.metadata()
    meta["k"] = json.dumps([9, 3, 6])
    lying = tmp_path / "lying.safetensors"
    save_file(tensors, str(lying), metadata=meta)
    with pytest.raises(DictionaryError, match=r"field 'k' is \[9, 3, 6\] but the tensors hold \[10, 3, 6\]"):
        ConfounderDictionary.load(lying)

    meta = d.metadata()
    del meta["checkpoint_hash"]
    save_file(tensors, str(lying), metadata=meta)
    with pytest.raises(DictionaryError, match="lacks field 'checkpoint_hash'"):
        ConfounderDictionary.load(lying)


def test_tensors_of_different_widths_are_rejected():
    with pytest.raises(DictionaryError, match="different widths"):
        ConfounderDictionary(Z_o=torch.zeros(2, 4), Z_m=torch.zeros(2, 8), Z_a=torch.zeros(2, 4),
                             algorithm="kmeans", seed=0, checkpoint_hash="x")


def test_sha256_of_file(tmp_path):
    import hashlib

    path = tmp_path / "ckpt.pt"
    path.write_bytes(b"abc" * 1000)
    assert sha256_of_file(path, chunk_bytes=7) == hashlib.sha256(b"abc" * 1000).hexdigest()


def test_every_flipped_data_byte_is_caught_by_the_content_hash(tmp_path):
    path = _dictionary(k=(2, 1, 1), D=4).save(tmp_path / "d.safetensors")
    data = path.read_bytes()
    header = 8 + int.from_bytes(data[:8], "little")
    for offset in range(header, len(data)):  # every byte of the tensor data, one at a time
        bad = bytearray(data)
        bad[offset] ^= 0x01  # the smallest change: one low bit
        path.write_bytes(bytes(bad))
        with pytest.raises(DictionaryError, match="d.safetensors.*'tensor_sha256'"):
            ConfounderDictionary.load(path)


def test_nan_or_inf_prototypes_are_refused():
    d = _dictionary()
    for value in (float("nan"), float("inf")):
        Z_a = d.Z_a.clone()
        Z_a[1, 2] = value
        with pytest.raises(DictionaryError, match="tensor Z_a holds NaN or inf"):
            ConfounderDictionary(Z_o=d.Z_o, Z_m=d.Z_m, Z_a=Z_a, algorithm="kmeans++", seed=0, checkpoint_hash="x")


def test_a_file_without_a_content_hash_loads_with_a_warning(tmp_path):
    from safetensors.torch import save

    d = _dictionary()
    meta = d.metadata()
    del meta["tensor_sha256"]
    path = tmp_path / "old.safetensors"
    path.write_bytes(save({"Z_o": d.Z_o, "Z_m": d.Z_m, "Z_a": d.Z_a}, metadata=meta))
    with pytest.warns(UserWarning, match="old.safetensors has no metadata field 'tensor_sha256'"):
        loaded = ConfounderDictionary.load(path)
    assert torch.equal(loaded.Z_o, d.Z_o)
