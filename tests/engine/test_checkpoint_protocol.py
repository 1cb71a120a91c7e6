"""The checkpoint protocol: the final checkpoint by default, selection only on scenes held out of
train (``train.select_on=train_holdout``), and no command scores a checkpoint on the split it
was selected on."""

import json
import os

import pytest
import torch
from sample_factory import write_store

from causalvad.cli import main
from causalvad.engine.run_config import run_preset
from causalvad.data.store import open_store
from causalvad.engine.checkpoint import CheckpointError, check_scorable, load_checkpoint, selected_on
from causalvad.engine.config import TrainConfig, check_train_config
from causalvad.engine.selection import IndexSampler, holdout_scenes, prepare_selection, split_by_scene
from causalvad.engine.train import train
from causalvad.eval.evaluate import evaluate

SCENES, FRAMES = 4, 4  # train: 4 scenes of 4 frames


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"), {"train": SCENES * FRAMES, "val": 4, "cf_other": 4},
                       frames_per_scene=FRAMES, num_shards=2, speed=lambda i: 3.0 + i % 3)


def _cfg(*extra):
    return run_preset("smoke", ["train.batch_size=4", "train.threads=1", *extra])


def _holdout_cfg(*extra):
    return _cfg("train.max_steps=0", "train.epochs=3", "train.select_on=train_holdout", "train.holdout_fraction=0.25", *extra)


@pytest.fixture(scope="module")
def final_run(store_dir, tmp_path_factory):
    run = tmp_path_factory.mktemp("final") / "run"
    train(_cfg("train.max_steps=2"), store_dir, run, progress=False)
    return run


@pytest.fixture(scope="module")
def legacy_best(final_run):
    """A best.pt as versions before the protocol wrote it: chosen by val plan L2, no selection record."""
    state = torch.load(final_run / "last.pt", weights_only=True)
    del state["selected_on"], state["selection"]
    path = final_run.parent / "legacy" / "best.pt"
    path.parent.mkdir()
    torch.save({**state, "best_val": 0.7}, path)
    return path


@pytest.fixture(scope="module")
def val_selected(final_run):
    """A checkpoint whose own record says it was selected on val (any file name)."""
    state = torch.load(final_run / "last.pt", weights_only=True)
    path = final_run.parent / "chosen-on-val.pt"
    torch.save({**state, "selected_on": "val"}, path)
    return path


# ---------------------------------------------------------------- the holdout slice

def test_the_holdout_is_whole_scenes_disjoint_from_training_and_deterministic():
    scenes = [f"s{i}" for i in range(20) for _ in range(1 + i % 4)]  # 20 scenes, 1-4 frames each
    held = holdout_scenes(scenes, 0.2, seed=3)
    assert len(held) == 4 and held == holdout_scenes(scenes, 0.2, seed=3)
    assert any(holdout_scenes(scenes, 0.2, seed=s) != held for s in range(4, 8))  # the seed draws it
    train_idx, hold_idx = split_by_scene(scenes, held)
    assert sorted(train_idx + hold_idx) == list(range(len(scenes))) and not set(train_idx) & set(hold_idx)
    assert {scenes[i] for i in hold_idx} == set(held) and not {scenes[i] for i in train_idx} & set(held)
    # whole scenes: every frame of a held scene is held out
    assert len(hold_idx) == sum(scenes.count(s) for s in held)
    assert holdout_scenes(scenes, 0.001, seed=0) and len(holdout_scenes(["a", "b"], 0.99, seed=0)) == 1
    with pytest.raises(ValueError, match="at least 2"):
        holdout_scenes(["a", "a", "a"], 0.5, seed=0)
    # the training sampler never yields a held-out frame, over epochs and ranks
    for rank in (0, 1):
        sampler = IndexSampler(train_idx, num_replicas=2, rank=rank, shuffle=True, seed=0, drop_last=True)
        for epoch in range(3):
            sampler.set_epoch(epoch)
            assert set(sampler) <= set(train_idx)


def test_prepare_selection_on_a_store(store_dir):
    store = open_store(store_dir, "train")
    train_idx, holdout, selection = prepare_selection(_holdout_cfg().train, store)
    held = selection.record()["holdout_scenes"]
    assert len(held) == 1 and len(holdout) == FRAMES and {s.scene for s in holdout} == set(held)
    assert not {store[i].scene for i in train_idx} & set(held) and len(train_idx) == (SCENES - 1) * FRAMES
    assert holdout.scene_starts().tolist() == [True] + [False] * (FRAMES - 1)
    assert prepare_selection(_cfg().train, store)[0] == list(range(len(store)))  # select_on=none: all of train


@pytest.mark.parametrize("field,value,needle", [
    ("select_on", "val", "train.select_on is 'val'"), ("select_on", "best", "train_holdout"),
    ("holdout_fraction", 0.0, "train.holdout_fraction"), ("holdout_fraction", 1.0, "train.holdout_fraction"),
    ("holdout_fraction", float("nan"), "train.holdout_fraction"),
])
def test_bad_selection_values_are_named(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        check_train_config(TrainConfig(**{field: value}))


# ---------------------------------------------------------------- select_on=none

def test_select_on_none_writes_the_final_checkpoint_only_and_evaluate_records_it(store_dir, final_run, capsys):
    files = set(os.listdir(final_run))
    assert "last.pt" in files and not {"best.pt", "selected.pt"} & files
    assert not [f for f in files if f.startswith("epoch-")]  # train.keep_epochs is off by default
    summary = json.loads((final_run / "summary.json").read_text())
    assert summary["final_checkpoint"] == "last.pt" and summary["selection"]["select_on"] == "none"
    assert any("val/plan_l2" in json.loads(line) for line in (final_run / "log.jsonl").read_text().splitlines())
    result = evaluate(store_dir, "val", checkpoint=final_run, progress=False)
    assert result["checkpoint"]["name"] == "last.pt" and result["checkpoint"]["chosen"] == "final"
    assert result["checkpoint"]["selected_on"] is None and result["checkpoint"]["step"] == 2
    out = final_run.parent / "m.json"
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", str(final_run), "--quiet",
                 "--out", str(out)]) == 0
    assert "last.pt (final, step 2)" in capsys.readouterr().out
    assert json.loads(out.read_text())["checkpoint"]["chosen"] == "final"


def test_keep_epochs_keeps_each_whole_epoch_and_a_run_folder_still_means_last(store_dir, tmp_path):
    run = tmp_path / "run"
    train(_cfg("train.max_steps=0", "train.epochs=2", "train.keep_epochs=true"), store_dir, run, progress=False)
    steps_per_epoch = SCENES * FRAMES // 4
    first, second, last = (load_checkpoint(run / name) for name in ("epoch-001.pt", "epoch-002.pt", "last.pt"))
    assert (first["step"], first["epoch"], second["step"]) == (steps_per_epoch, 1, 2 * steps_per_epoch)
    assert all(torch.equal(second["model"][k], last["model"][k]) for k in last["model"])
    assert any(not torch.equal(first["model"][k], last["model"][k]) for k in last["model"])
    assert selected_on(first) is None and load_checkpoint(run)["path"] == str(run / "last.pt")
    # a run stopped mid-epoch by max_steps keeps no partial epoch
    partial = tmp_path / "partial"
    train(_cfg(f"train.max_steps={steps_per_epoch + 1}", "train.keep_epochs=true"), store_dir, partial, progress=False)
    assert sorted(f for f in os.listdir(partial) if f.startswith("epoch-")) == ["epoch-001.pt"]


def test_reproduce_scores_and_records_the_final_checkpoint(store_dir, final_run, tmp_path):
    from causalvad.reproduce.pipeline import _Evaluator, _scored_checkpoints, final_checkpoint

    assert final_checkpoint(final_run).name == "last.pt"
    result = _Evaluator(tmp_path, store_dir, progress=False).metrics("VAD", 0, final_run, "val")
    assert result["checkpoint"]["name"] == "last.pt" and result["checkpoint"]["chosen"] == "final"
    recorded = _scored_checkpoints(final_run.parent, {"VAD": [(0, final_run)]})
    assert recorded["VAD"][0]["file"] == "run/last.pt" and recorded["VAD"][0]["chosen"] == "final"


# ---------------------------------------------------------------- select_on=train_holdout

def test_train_holdout_selects_by_the_holdout_score_and_never_trains_on_it(store_dir, tmp_path, monkeypatch):
    import causalvad.engine.train as engine_train

    scores, scored_scenes, trained_scenes = iter([3.0, 1.0, 2.0]), [], set()
    real_collate = engine_train.collate

    def fake_score(model, holdout, cfg, device):
        scored_scenes.append(sorted({s.scene for s in holdout}))
        return {"holdout/plan_l2": next(scores)}

    def recording_collate(samples, *args, **kwargs):
        trained_scenes.update(s.scene for s in samples)
        return real_collate(samples, *args, **kwargs)

    monkeypatch.setattr(engine_train, "score_holdout", fake_score)
    monkeypatch.setattr(engine_train, "collate", recording_collate)
    run = tmp_path / "run"
    summary = train(_holdout_cfg(), store_dir, run, progress=False)
    steps_per_epoch = (SCENES - 1) * FRAMES // 4
    assert summary["steps"] == 3 * steps_per_epoch
    held = summary["selection"]["holdout_scenes"]
    assert len(held) == 1 and scored_scenes == [held] * 3 and not trained_scenes & set(held)
    assert trained_scenes == {f"train-{i}" for i in range(SCENES)} - set(held)
    selected = load_checkpoint(run / "selected.pt")
    assert selected["step"] == 2 * steps_per_epoch  # the epoch that scored 1.0
    assert selected["selected_on"] == "train_holdout" and selected_on(selected) == "train_holdout"
    assert selected["selection"]["holdout_scenes"] == held and selected["selection"]["best_score"] == 1.0
    assert summary["selection"]["best_step"] == 2 * steps_per_epoch and summary["selection"]["checkpoint"] == "selected.pt"
    assert json.loads((run / "summary.json").read_text())["selection"]["holdout_scenes"] == held
    last = load_checkpoint(run / "last.pt")
    assert last["selected_on"] is None and last["step"] == 3 * steps_per_epoch and last["selection"]["best_step"] == 2 * steps_per_epoch
    assert not (run / "best.pt").exists()
    logged = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["holdout/plan_l2"] for r in logged if "holdout/plan_l2" in r] == [3.0, 1.0, 2.0]
    assert all("val/plan_l2" in r for r in logged if "holdout/plan_l2" in r)  # val still logged, choosing nothing

    # a run folder still means its final checkpoint; selected.pt is scored when named, on val it is allowed
    assert evaluate(store_dir, "val", checkpoint=run, progress=False)["checkpoint"]["name"] == "last.pt"
    result = evaluate(store_dir, "val", checkpoint=run / "selected.pt", progress=False)
    assert result["checkpoint"]["chosen"] == "selected on train_holdout" and result["checkpoint"]["step"] == 2 * steps_per_epoch
    # ... but not on train, which holds the scenes it was selected on
    with pytest.raises(CheckpointError, match="selected on train_holdout.*split 'train'"):
        evaluate(store_dir, "train", checkpoint=run / "selected.pt", progress=False)


@pytest.mark.parametrize("kill_file,kill_step", [("last.pt", 3), ("selected.pt", 3), ("last.pt", 4)])
def test_a_train_holdout_run_resumes_to_the_same_selection(store_dir, tmp_path, monkeypatch, kill_file, kill_step):
    """Killed right after the checkpoint at an epoch's end (step 3: after its holdout pass), right
    after the first selected.pt, or mid-epoch: the resumed run selects what the whole run did."""
    import causalvad.engine.train as engine_train

    cfg = _holdout_cfg("train.checkpoint_every_steps=1")
    full, part = tmp_path / "full", tmp_path / "part"
    train(cfg, store_dir, full, progress=False)
    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        if path.name == kill_file and state["step"] == kill_step:
            raise KeyboardInterrupt

    monkeypatch.setattr(engine_train, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, store_dir, part, progress=False)
    monkeypatch.setattr(engine_train, "save_checkpoint", real_save)
    train(cfg, store_dir, part, resume=True, progress=False)
    a, b = load_checkpoint(full / "selected.pt"), load_checkpoint(part / "selected.pt")
    assert a["step"] == b["step"] and a["selection"] == b["selection"]
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    holdout_log = lambda run: [{k: v for k, v in json.loads(line).items() if k.startswith("holdout/")}  # noqa: E731
                               for line in (run / "log.jsonl").read_text().splitlines() if "holdout/plan_l2" in line]
    assert holdout_log(full) == holdout_log(part) and len(holdout_log(full)) == 3


def test_an_old_checkpoint_with_best_val_still_resumes(store_dir, tmp_path, monkeypatch):
    import causalvad.engine.train as engine_train

    run, cfg = tmp_path / "run", _cfg("train.max_steps=4", "train.checkpoint_every_steps=2")
    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        if state["step"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(engine_train, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, store_dir, run, progress=False)
    monkeypatch.setattr(engine_train, "save_checkpoint", real_save)
    state = torch.load(run / "last.pt", weights_only=True)
    del state["selected_on"], state["selection"], state["config"]["train"]["select_on"], state["config"]["train"]["holdout_fraction"]
    torch.save({**state, "best_val": 0.5}, run / "last.pt")  # the format before the protocol
    assert load_checkpoint(run / "last.pt")["best_val"] == 0.5
    assert selected_on(load_checkpoint(run / "last.pt")) is None  # an old last.pt is still the final one
    summary = train(cfg, store_dir, run, resume=True, progress=False)
    assert summary["steps"] == 4 and load_checkpoint(run / "last.pt")["selected_on"] is None
    assert not (run / "best.pt").exists() and not (run / "selected.pt").exists()


# ---------------------------------------------------------------- no command scores a checkpoint on its selection split

def _evaluate_cmd(store_dir, checkpoint, split, tmp_path, capsys):
    evaluate(store_dir, split, checkpoint=checkpoint, progress=False)


def _predict_cmd(store_dir, checkpoint, split, tmp_path, capsys):
    code = main(["predict", "--data", str(store_dir), "--split", split, "--checkpoint", str(checkpoint),
                 "--out", str(tmp_path / "p.npz"), "--quiet"])
    if code != 0:
        raise CheckpointError(capsys.readouterr().err)


def _audit_cmd(store_dir, checkpoint, split, tmp_path, capsys):
    from causalvad.eval.planners import load_planner

    load_planner(str(checkpoint), store_dir)  # every audit scores val


def _reproduce_cmd(store_dir, checkpoint, split, tmp_path, capsys):
    import causalvad.reproduce.pipeline as reproduce

    real = reproduce.final_checkpoint
    reproduce.final_checkpoint = lambda run: checkpoint  # as if reproduce picked this file
    try:
        reproduce._Evaluator(tmp_path, store_dir, progress=False).metrics("VAD", 0, checkpoint.parent, split)
    finally:
        reproduce.final_checkpoint = real


COMMANDS = {"evaluate": _evaluate_cmd, "predict": _predict_cmd, "audit": _audit_cmd, "reproduce": _reproduce_cmd}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("kind", ["legacy best.pt", "selected_on=val"])
def test_no_command_scores_a_checkpoint_on_the_split_it_was_selected_on(command, kind, store_dir, final_run,
                                                                         legacy_best, val_selected, tmp_path, capsys):
    checkpoint = legacy_best if kind == "legacy best.pt" else val_selected
    with pytest.raises((CheckpointError, ValueError), match="selected on val"):
        COMMANDS[command](store_dir, checkpoint, "val", tmp_path, capsys)
    # the same command scores the run's final checkpoint on val
    COMMANDS[command](store_dir, final_run / "last.pt", "val", tmp_path, capsys)


def test_a_val_selected_checkpoint_is_refused_on_val_only(store_dir, legacy_best, val_selected, capsys):
    for checkpoint in (legacy_best, val_selected):
        result = evaluate(store_dir, "cf_other", checkpoint=checkpoint, progress=False)
        assert result["checkpoint"]["chosen"] == "selected on val"
    assert "legacy" in evaluate(store_dir, "cf_other", checkpoint=legacy_best, progress=False)["checkpoint"]
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", str(legacy_best), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "best.pt was selected on val" in err and "last.pt" in err  # says why and what to score instead
    check_scorable(load_checkpoint(val_selected), "train", "evaluate")  # selected on val: other splits are fine


def test_a_run_folder_never_means_a_selected_checkpoint(legacy_best, tmp_path):
    # a folder with only a legacy best.pt is not silently scored through it
    with pytest.raises(CheckpointError, match="holds no last.pt"):
        load_checkpoint(legacy_best.parent)
