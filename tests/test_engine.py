import json
import os
import subprocess
import sys

import pytest
import torch
from sample_factory import make_sample

from causalvad.config import load_run_config, run_preset
from causalvad.data.store import StoreWriter
from causalvad.engine.checkpoint import CheckpointError, load_checkpoint
from causalvad.engine.inference import load_trained, predict
from causalvad.engine.schedule import lr_factor
from causalvad.engine.train import NonFiniteLossError, train


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    for split, n in (("train", 8), ("val", 4)):
        writer = StoreWriter(root, split, {"test": True}, num_shards=2)
        samples = [make_sample(i, scene=f"{split}-{i // 4}", speed=3.0 + i % 3) for i in range(n)]
        writer.write_shard(0, samples[: n // 2])
        writer.write_shard(1, samples[n // 2:])
        writer.finish()
    return root


def _cfg(steps=4, **extra):
    overrides = [f"train.max_steps={steps}", "train.batch_size=2", "train.checkpoint_every_steps=2", "train.threads=1"]
    return run_preset("smoke", overrides + [f"{k}={v}" for k, v in extra.items()])


def test_lr_schedule_warms_up_then_anneals():
    assert lr_factor(0, 100, 10, 1 / 3, 1e-3) == pytest.approx(1 / 3, rel=1e-3)
    assert lr_factor(10, 100, 10, 1 / 3, 1e-3) < 1.0
    assert lr_factor(100, 100, 10, 1 / 3, 1e-3) == pytest.approx(1e-3)
    assert lr_factor(50, 100, 0, 1 / 3, 1e-3) == pytest.approx(0.5 * (1 + 1e-3), rel=1e-6)


def test_train_writes_run_and_resume_is_bit_for_bit(store_dir, tmp_path):
    full = tmp_path / "full"
    train(_cfg(6), store_dir, full, progress=False)
    assert {"config.yaml", "log.jsonl", "last.pt", "best.pt", "summary.json"} <= set(os.listdir(full))
    assert load_run_config(full / "config.yaml").train.max_steps == 6

    # the same run, interrupted right after its step-4 checkpoint, then resumed
    import causalvad.engine.train as engine_train

    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        if state["step"] == 4:
            raise KeyboardInterrupt

    part = tmp_path / "part"
    engine_train.save_checkpoint = save_then_die
    try:
        with pytest.raises(KeyboardInterrupt):
            train(_cfg(6), store_dir, part, progress=False)
    finally:
        engine_train.save_checkpoint = real_save
    assert torch.load(part / "last.pt", weights_only=True)["step"] == 4
    train(_cfg(6), store_dir, part, resume=True, progress=False)
    a = torch.load(full / "last.pt", weights_only=True)["model"]
    b = torch.load(part / "last.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(line)["step"] for line in (part / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps)


def test_a_finished_run_is_not_overwritten(store_dir, tmp_path):
    train(_cfg(2), store_dir, tmp_path / "run", progress=False)
    before = (tmp_path / "run" / "last.pt").read_bytes()
    with pytest.raises(FileExistsError, match="finished run .*choose another --out"):
        train(_cfg(2), store_dir, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "last.pt").read_bytes() == before


def test_corrupt_and_mismatched_checkpoints_are_named(store_dir, tmp_path):
    run = tmp_path / "run"
    train(_cfg(2), store_dir, run, progress=False)
    bad = tmp_path / "bad.pt"
    bad.write_bytes((run / "last.pt").read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt.*corrupt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nothing.pt")
    state = torch.load(run / "last.pt", weights_only=True)
    first = next(iter(state["model"]))
    state["model"][first] = torch.zeros(3, 3, 3)
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_trained(tmp_path / "mismatch.pt")


def test_non_finite_loss_stops_with_the_term_and_step(store_dir, tmp_path, monkeypatch):
    import causalvad.model.vad as vad

    real = vad.vad_loss

    def poisoned(outputs, targets, cfg):
        terms = real(outputs, targets, cfg)
        name = next(k for k in terms if k != "total")
        terms[name] = terms[name] * float("nan")
        return terms

    monkeypatch.setattr(vad, "vad_loss", poisoned)
    with pytest.raises(NonFiniteLossError, match="at step 0"):
        train(_cfg(2), store_dir, tmp_path / "run", progress=False)


def test_predict_returns_documented_arrays(store_dir, tmp_path):
    from causalvad.data.store import open_store

    train(_cfg(2), store_dir, tmp_path / "run", progress=False)
    model, _, _ = load_trained(tmp_path / "run")
    preds = predict(model, open_store(store_dir, "val"), batch_size=3, progress=False)
    assert preds["plan"].shape == (4, 6, 2)
    assert list(preds["token"]) == [s.token for s in open_store(store_dir, "val")]
    for name in ("det_boxes", "det_scores", "map_polylines", "motion_trajs", "ego_query", "ego_agent_attention"):
        assert len(preds[name]) == 4, name


def test_torchrun_two_processes_keep_replicas_identical(store_dir, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "causalvad", "train", "--data", str(store_dir), "--out", str(run), "--preset", "smoke", "--quiet",
           "train.max_steps=3", "train.batch_size=2", "train.threads=1"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["world_size"] == 2
    a, b = summary["replica_checksums"]
    assert a == b


def test_unreadable_run_config_is_named(tmp_path):
    from causalvad.config import ConfigError

    bad = tmp_path / "config.yaml"
    bad.write_text("train: [unclosed")
    with pytest.raises(ConfigError, match="config.yaml is not valid YAML"):
        load_run_config(bad)
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_run_config(bad)
