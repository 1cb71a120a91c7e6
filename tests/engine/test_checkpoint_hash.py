"""Checkpoints carry a hash of their tensors, checked on every load; identical runs write identical files."""

from __future__ import annotations

import pytest
import torch

from causalvad.engine.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, state_sha256
from causalvad.engine.run_config import run_preset
from causalvad.engine.train import train
from causalvad.hashing import sha256_of_file


def _state():
    return {"model": {"w": torch.arange(16, dtype=torch.float32), "b": torch.zeros(3)}, "step": 0, "epoch": 0, "config": {}}


def test_a_byte_flipped_inside_a_tensor_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "last.pt"
    save_checkpoint(path, _state())
    assert load_checkpoint(path)["tensor_sha256"] == state_sha256(_state() | {"format": "causalvad-checkpoint/1"})
    data = bytearray(path.read_bytes())
    at = data.find(torch.arange(16, dtype=torch.float32).numpy().tobytes())
    assert at > 0
    data[at + 21] ^= 0x01  # one bit of w[5], inside the tensor's storage: the zip itself still reads
    path.write_bytes(bytes(data))
    assert torch.load(path, weights_only=True)["model"]["w"][5] != 5.0  # torch alone would not notice
    with pytest.raises(CheckpointError, match=rf"{path}: its tensors do not match its field 'tensor_sha256'"):
        load_checkpoint(path)


def test_the_hash_sees_every_tensor_its_place_and_dtype():
    base = state_sha256(_state())
    moved = _state()
    moved["model"]["v"] = moved["model"].pop("w")
    retyped = _state()
    retyped["model"]["w"] = retyped["model"]["w"].double()
    plain = _state() | {"step": 7}
    assert len({base, state_sha256(moved), state_sha256(retyped)}) == 3
    assert state_sha256(plain) == base  # plain values are the config's business, not the hash's


def test_bit_identical_runs_record_equal_hashes_and_write_equal_files(small_store, tmp_path):
    cfg = run_preset("smoke", ["train.max_steps=2", "train.batch_size=2", "train.threads=1"])
    for name in ("a", "b"):
        train(cfg, small_store, tmp_path / name, progress=False)
    a, b = (load_checkpoint(tmp_path / name / "last.pt") for name in ("a", "b"))
    assert a["tensor_sha256"] == b["tensor_sha256"]
    assert sha256_of_file(tmp_path / "a" / "last.pt") == sha256_of_file(tmp_path / "b" / "last.pt")
