import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from sample_factory import make_sample

from causalvad.engine.run_config import load_run_config, run_preset
from causalvad.data.store import StoreWriter
from causalvad.engine.checkpoint import CheckpointError, load_checkpoint, state_sha256
from causalvad.engine.inference import load_trained, predict
from causalvad.engine.schedule import lr_factor
from causalvad.engine.train import train
from causalvad.errors import NonFiniteLossError


def _cfg(steps=4, **extra):
    overrides = [f"train.max_steps={steps}", "train.batch_size=2", "train.checkpoint_every_steps=2", "train.threads=1"]
    return run_preset("smoke", overrides + [f"{k}={v}" for k, v in extra.items()])


def test_lr_schedule_warms_up_then_anneals():
    assert lr_factor(0, 100, 10, 1 / 3, 1e-3) == pytest.approx(1 / 3, rel=1e-3)
    # past warm-up: cosine at progress 0.1 = 1e-3 + 0.999 * 0.5 * (1 + cos(0.1 pi)) = 0.975552730...
    assert lr_factor(10, 100, 10, 1 / 3, 1e-3) == pytest.approx(1e-3 + 0.999 * 0.5 * (1 + math.cos(0.1 * math.pi)), rel=1e-12)
    assert lr_factor(10, 100, 10, 1 / 3, 1e-3) == pytest.approx(0.9755527, abs=1e-7)
    assert lr_factor(100, 100, 10, 1 / 3, 1e-3) == pytest.approx(1e-3)
    assert lr_factor(50, 100, 0, 1 / 3, 1e-3) == pytest.approx(0.5 * (1 + 1e-3), rel=1e-6)


def test_train_writes_run_and_resume_is_bit_for_bit(small_store, tmp_path):
    full = tmp_path / "full"
    train(_cfg(6), small_store, full, progress=False)
    assert {"config.yaml", "log.jsonl", "last.pt", "summary.json"} <= set(os.listdir(full))
    assert not {"best.pt", "selected.pt"} & set(os.listdir(full))  # select_on=none: the final checkpoint only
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
            train(_cfg(6), small_store, part, progress=False)
    finally:
        engine_train.save_checkpoint = real_save
    assert torch.load(part / "last.pt", weights_only=True)["step"] == 4
    train(_cfg(6), small_store, part, resume=True, progress=False)
    a = torch.load(full / "last.pt", weights_only=True)["model"]
    b = torch.load(part / "last.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    steps = [json.loads(line)["step"] for line in (part / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps)


def test_a_finished_run_is_not_overwritten(small_store, tmp_path):
    train(_cfg(2), small_store, tmp_path / "run", progress=False)
    before = (tmp_path / "run" / "last.pt").read_bytes()
    with pytest.raises(FileExistsError, match="finished run .*choose another --out"):
        train(_cfg(2), small_store, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "last.pt").read_bytes() == before


def test_corrupt_and_mismatched_checkpoints_are_named(small_store, tmp_path):
    run = tmp_path / "run"
    train(_cfg(2), small_store, run, progress=False)
    bad = tmp_path / "bad.pt"
    bad.write_bytes((run / "last.pt").read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt.*corrupt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nothing.pt")
    state = torch.load(run / "last.pt", weights_only=True)
    first = next(iter(state["model"]))
    state["model"][first] = torch.zeros(3, 3, 3)
    state["tensor_sha256"] = state_sha256(state)  # a well-formed checkpoint of another shape, not a tampered one
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_trained(tmp_path / "mismatch.pt")


def test_non_finite_loss_stops_with_the_term_and_step(small_store, tmp_path, monkeypatch):
    import causalvad.engine.train as train_module

    real = train_module.loss_function

    def poisoned_loss_function(cfg):
        loss = real(cfg)

        def poisoned(outputs, targets):
            terms = loss(outputs, targets)
            name = next(k for k in terms if k != "total")
            terms[name] = terms[name] * float("nan")
            return terms

        return poisoned

    monkeypatch.setattr(train_module, "loss_function", poisoned_loss_function)
    with pytest.raises(NonFiniteLossError, match="at step 0"):
        train(_cfg(2), small_store, tmp_path / "run", progress=False)


def test_predict_returns_documented_arrays(small_store, tmp_path):
    from causalvad.data.store import open_store

    train(_cfg(2), small_store, tmp_path / "run", progress=False)
    model, _, _ = load_trained(tmp_path / "run")
    preds = predict(model, open_store(small_store, "val"), batch_size=3, progress=False)
    assert preds["plan"].shape == (4, 6, 2)
    assert list(preds["token"]) == [s.token for s in open_store(small_store, "val")]
    for name in ("det_boxes", "det_scores", "map_polylines", "motion_trajs", "ego_query", "ego_agent_attention"):
        assert len(preds[name]) == 4, name


def test_torchrun_two_processes_keep_replicas_identical(small_store, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "causalvad", "train", "--data", str(small_store), "--out", str(run), "--preset", "smoke", "--quiet",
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


@pytest.mark.slow
def test_torchrun_rank_that_dies_stops_the_run_and_resume_finishes_it(small_store, tmp_path):
    """Rank 1 exits at step 5 (the fault-injection hook); the other rank must not hang, the command
    must fail, and --resume must continue from last.pt (step 4) to the end."""
    import time

    from causalvad.engine.train import FAULT_KILL_ENV

    run = tmp_path / "ddp"
    base = {k: v for k, v in os.environ.items() if k != FAULT_KILL_ENV}
    env = {**base, "OMP_NUM_THREADS": "1", "CAUSALVAD_DIST_TIMEOUT_S": "60"}
    # the agent polls its workers every 1 s: rank 0 (blocked in a collective) sees the reset first
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--monitor-interval", "1",
           "-m", "causalvad", "train", "--data", str(small_store), "--out", str(run), "--preset", "smoke", "--quiet",
           "train.max_steps=6", "train.batch_size=2", "train.threads=1", "train.checkpoint_every_steps=2"]
    started = time.monotonic()
    died = subprocess.run(cmd, capture_output=True, text=True, env={**env, FAULT_KILL_ENV: "1:5"}, timeout=240)
    elapsed = time.monotonic() - started
    assert died.returncode != 0, died.stderr[-3000:]
    assert elapsed < 180, f"the surviving rank took {elapsed:.0f} s to stop"
    assert "rank 1 exits at step 5" in died.stderr
    # torchrun names the first failure it polls: the dead rank (exit 13) or, when rank 0 has already
    # stopped with its clear error, rank 0 (exit 1); which comes first is a race
    assert ("failed (exitcode: 13) local_rank: 1" in died.stderr
            or "failed (exitcode: 1) local_rank: 0" in died.stderr), died.stderr[-3000:]
    # the survivor's own error: no traceback, where it stopped and how to go on
    assert ("causalvad train: error: rank 0 of 2 stopped at step 5: " in died.stderr
            and f"rerun the same command with --resume to continue from {run / 'last.pt'} (step 4)" in died.stderr), died.stderr[-3000:]
    assert "[rank0]: Traceback" not in died.stderr
    assert not (run / "summary.json").exists()
    assert load_checkpoint(run / "last.pt")["step"] == 4

    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env, timeout=240)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["world_size"] == 2
    a, b = summary["replica_checksums"]
    assert a == b
    steps = [json.loads(line)["step"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 6


@pytest.fixture(scope="module")
def trained_model(small_store, tmp_path_factory):
    run = tmp_path_factory.mktemp("predict_run") / "run"
    train(_cfg(2), small_store, run, progress=False)
    model, _, _ = load_trained(run)
    return model


def test_predict_does_not_depend_on_the_batch_size_and_plan_is_the_forward(small_store, trained_model):
    from causalvad.data.batch import collate
    from causalvad.data.store import open_store

    val = open_store(small_store, "val")
    one = predict(trained_model, val, batch_size=1, progress=False)
    three = predict(trained_model, val, batch_size=3, progress=False)  # batches of 3 and 1
    assert list(one["token"]) == list(three["token"]) == [s.token for s in val]
    for name in ("plan", "plan_all", "det_boxes", "motion_trajs", "ego_query"):
        assert one[name].shape == three[name].shape, name
        assert float(abs(one[name] - three[name]).max()) <= 1e-5, name
    with torch.no_grad():
        direct = trained_model(collate([val[i] for i in range(len(val))]).inputs).plan.numpy()
    assert direct.shape == (4, 6, 2)
    assert float(abs(one["plan"] - direct).max()) <= 1e-5
    assert float(abs(one["plan"]).max()) > 0  # a real plan, not zeros on both sides


def test_temporal_predict_carries_the_bev_within_a_scene_and_resets_it_at_a_scene_start(tmp_path, trained_model):
    """A temporal model (the camera encoder's contract) runs scenes side by side in lanes; frame k of a
    scene gets frame k-1's BEV in its lane's row, a scene's first frame is marked scene_start. Two
    scenes of 3 and 2 frames over 4 lanes: steps (0, 3), (1, 4), (2)."""
    from causalvad.data.store import open_store

    root = tmp_path / "store"
    writer = StoreWriter(root, "val", {"test": True}, num_shards=1)
    writer.write_shard(0, [make_sample(i, scene="A" if i < 3 else "B") for i in range(5)])
    writer.finish()

    class Recording(torch.nn.Module):
        temporal = True

        def __init__(self, inner):
            super().__init__()
            self.inner, self.calls = inner, []

        def forward(self, inputs, prev_bev=None):
            outputs = self.inner(inputs)
            outputs.bev = outputs.bev + 100.0 * (len(self.calls) + 1)  # a BEV unique to this call
            self.calls.append((inputs.scene_start.tolist(), prev_bev, outputs.bev.clone()))
            return outputs

    recorder = Recording(trained_model)
    store = open_store(root, "val")
    preds = predict(recorder, store, batch_size=4, progress=False)
    assert list(preds["token"]) == [s.token for s in store]  # back in store order
    assert [starts for starts, _, _ in recorder.calls] == [[True, True], [False, False], [False]]
    (_, first_prev, first_bev), (_, second_prev, second_bev), (_, third_prev, _) = recorder.calls
    assert first_prev is None
    assert torch.equal(second_prev, first_bev)  # frames 1 and 4 read frames 0 and 3
    assert torch.equal(third_prev, second_bev[:1])  # frame 2 reads frame 1 (lane 0)


def test_scene_lanes_by_hand():
    from causalvad.engine.inference import scene_lanes

    # scenes of 4, 2, 3 frames over 2 lanes: lane 0 takes A (4), lane 1 takes B (2) then C (3)
    starts = np.array([1, 0, 0, 0, 1, 0, 1, 0, 0], bool)
    steps = scene_lanes(starts, 2)
    assert [lanes.tolist() for lanes, _ in steps] == [[0, 1]] * 4 + [[1]]
    assert [frames.tolist() for _, frames in steps] == [[0, 4], [1, 5], [2, 6], [3, 7], [8]]
    # frame 0 always begins a scene; one lane is store order
    assert [f.tolist() for _, f in scene_lanes(np.zeros(3, bool), 1)] == [[0], [1], [2]]
    assert scene_lanes(np.zeros(0, bool), 4) == []


def test_temporal_predict_in_lanes_equals_one_frame_at_a_time(tmp_path):
    from causalvad.data.store import open_store
    from causalvad.engine.build import build_model

    root = tmp_path / "store"
    writer = StoreWriter(root, "val", {"test": True}, num_shards=2)
    writer.write_shard(0, [make_sample(i, scene="A" if i < 3 else "B") for i in range(5)])
    writer.write_shard(1, [make_sample(i, scene="C") for i in range(5, 9)])
    writer.finish()
    torch.manual_seed(0)
    model = build_model(run_preset("smoke", ["model.raster_temporal=true"])).eval()
    assert model.temporal
    torch.nn.init.normal_(model.bev_encoder.fuse.weight, std=0.3)  # zero at init: make the previous BEV count
    store = open_store(root, "val")
    one = predict(model, store, batch_size=1, progress=False)
    lanes = predict(model, store, batch_size=3, progress=False)
    assert list(one["token"]) == list(lanes["token"]) == [s.token for s in store]
    for name in ("plan", "det_boxes", "ego_query"):
        assert float(abs(one[name] - lanes[name]).max()) <= 1e-5, name
    # the control: every frame alone (no previous BEV) predicts differently past each scene's first frame
    alone = predict(model, store, batch_size=1, limit=1, progress=False)
    assert float(abs(alone["ego_query"][0] - one["ego_query"][0]).max()) <= 1e-6
    from causalvad.data.batch import collate

    with torch.no_grad():
        fresh = model(collate([store[1]], scene_start=[True]).inputs).ego_query.numpy()
    assert float(abs(fresh[0] - one["ego_query"][1]).max()) > 1e-3


def test_distributed_timeout_is_bounded_and_named(monkeypatch):
    import datetime

    from causalvad.engine.train import dist_timeout

    monkeypatch.delenv("CAUSALVAD_DIST_TIMEOUT_S", raising=False)
    assert dist_timeout() == datetime.timedelta(seconds=300)
    monkeypatch.setenv("CAUSALVAD_DIST_TIMEOUT_S", "45.5")
    assert dist_timeout() == datetime.timedelta(seconds=45.5)
    for bad in ("0", "-3", "nan", "inf", "soon"):
        monkeypatch.setenv("CAUSALVAD_DIST_TIMEOUT_S", bad)
        with pytest.raises(ValueError, match=f"CAUSALVAD_DIST_TIMEOUT_S='{bad}': expected a positive number of seconds"):
            dist_timeout()


def test_sparsedrive_trains_with_its_own_loss_terms(small_store, tmp_path):
    cfg = run_preset("sparse-smoke", ["train.max_steps=2", "train.batch_size=2", "train.log_every_steps=1", "train.threads=1"])
    train(cfg, small_store, tmp_path / "run", progress=False)
    records = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    steps = [r for r in records if "loss/total" in r]
    vals = [r for r in records if "val/total" in r]
    for record, prefix in ((steps[-1], "loss/"), (vals[-1], "val/")):
        for term in ("plan_mode_reg", "plan_mode_cls", "ego_status"):
            assert math.isfinite(record[prefix + term]) and record[prefix + term] > 0.0
