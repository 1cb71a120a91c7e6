"""reproduce's side-by-side trainings (reproduce/parallel_training.py)."""

import json

import pytest
import torch

from causalvad.engine.run_config import run_preset
from causalvad.engine.checkpoint import load_checkpoint
from causalvad.reproduce.parallel_training import (
    TrainingJob,
    _logged_step,
    train_beside,
    train_side_by_side,
    train_stage,
    worker_layout,
)


def _cfg(seed: int):
    return run_preset("smoke", ["train.max_steps=3", "train.batch_size=2", "train.checkpoint_every_steps=2", f"train.seed={seed}"])


@pytest.mark.parametrize("jobs, threads, pending, expected", [
    (2, 2, 3, (2, 1)),    # this machine: two at once, one thread each
    (16, 16, 2, (2, 8)),  # more cores than trainings: the threads are shared out
    (1, 2, 3, (1, 2)),    # --jobs 1: one at a time with every thread
    (4, 1, 3, (1, 1)),    # one thread: never more processes than threads
    (3, 8, 3, (3, 2)),    # 8 // 3 threads each, rounded down
])
def test_worker_layout(jobs, threads, pending, expected):
    assert worker_layout(jobs, threads, pending) == expected


def test_worker_layout_refuses_nonpositive_counts():
    with pytest.raises(ValueError, match="--jobs"):
        worker_layout(0, 2, 1)


def test_side_by_side_runs_equal_the_same_runs_trained_alone_with_one_thread(small_store, tmp_path):
    jobs = [TrainingJob(f"s{seed}", _cfg(seed), small_store, tmp_path / "together" / f"s{seed}") for seed in (0, 1)]
    train_side_by_side(jobs, max_jobs=2, threads=2, progress=False)
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # what each worker ran with
    try:
        for seed in (0, 1):
            train_stage(_cfg(seed), small_store, tmp_path / "alone" / f"s{seed}", None, progress=False)
    finally:
        torch.set_num_threads(before)
    for seed in (0, 1):
        together = load_checkpoint(tmp_path / "together" / f"s{seed}" / "last.pt")
        alone = load_checkpoint(tmp_path / "alone" / f"s{seed}" / "last.pt")
        assert together["step"] == alone["step"] == 3
        for key, value in alone["model"].items():
            assert torch.equal(together["model"][key], value), key
    seed0 = load_checkpoint(tmp_path / "together" / "s0" / "last.pt")["model"]
    seed1 = load_checkpoint(tmp_path / "together" / "s1" / "last.pt")["model"]
    assert any(not torch.equal(seed0[k], seed1[k]) for k in seed0)  # two runs, not one run twice


def test_a_finished_run_is_not_trained_again(small_store, tmp_path):
    job = TrainingJob("s0", _cfg(0), small_store, tmp_path / "s0")
    train_side_by_side([job], max_jobs=2, threads=2, progress=False)
    stamp = (tmp_path / "s0" / "summary.json").stat().st_mtime_ns
    train_side_by_side([job, job], max_jobs=2, threads=2, progress=False)
    assert (tmp_path / "s0" / "summary.json").stat().st_mtime_ns == stamp


def test_a_failed_training_is_named_after_the_others_finish(small_store, tmp_path):
    good = TrainingJob("good", _cfg(0), small_store, tmp_path / "good")
    bad = TrainingJob("bad", _cfg(1), tmp_path / "no-such-world", tmp_path / "bad")
    with pytest.raises(RuntimeError, match=r"training bad into .*bad failed"):
        train_side_by_side([bad, good], max_jobs=2, threads=2, progress=False)
    assert (tmp_path / "good" / "summary.json").exists()
    assert not (tmp_path / "bad" / "summary.json").exists()


def test_logged_step_reads_the_last_whole_record(tmp_path):
    log = tmp_path / "log.jsonl"
    assert _logged_step(log) == 0  # not written yet
    log.write_text(json.dumps({"step": 10}) + "\n" + json.dumps({"step": 20}) + "\n" + '{"step": 3')  # a line being written
    assert _logged_step(log) == 20


def test_background_trainings_run_while_this_process_works_and_stop_ends_them(small_store, tmp_path):
    import multiprocessing

    from causalvad.reproduce.parallel_training import BackgroundTrainings

    done = TrainingJob("done", _cfg(0), small_store, tmp_path / "done")
    BackgroundTrainings([done], 1, 1, progress=False).wait()
    assert (tmp_path / "done" / "summary.json").exists()

    endless = TrainingJob("endless", run_preset("smoke", ["train.max_steps=100000", "train.batch_size=2"]), small_store, tmp_path / "endless")
    background = BackgroundTrainings([endless], 1, 1, progress=False)
    background.stop()
    for child in multiprocessing.active_children():
        child.join(timeout=30)
    assert not multiprocessing.active_children()
    assert not (tmp_path / "endless" / "summary.json").exists()


def test_the_background_trainings_run_beside_the_scoring_which_waits_for_them_and_takes_every_thread_back(small_store, tmp_path):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    seen = []

    def meanwhile(lane):
        seen.append(torch.get_num_threads())  # the worker has the other thread
        lane.between()  # the trainings may still run: the scoring keeps one thread
        assert lane.wait_for([tmp_path / "c"]) is True  # blocks until c has trained
        assert (tmp_path / "c" / "summary.json").exists()
        assert lane.wait_for([tmp_path / "e"]) is True
        seen.append(torch.get_num_threads())  # every training has ended: taken back

    try:
        train_beside([TrainingJob("c", _cfg(0), small_store, tmp_path / "c"), TrainingJob("e", _cfg(2), small_store, tmp_path / "e")],
                     jobs=2, threads=2, meanwhile=meanwhile, progress=False)
        assert seen == [1, 2]
        assert torch.get_num_threads() == 2  # given back after
        with pytest.raises(ZeroDivisionError):  # a failing scoring stops the training and is raised
            train_beside([TrainingJob("d", _cfg(1), small_store, tmp_path / "d")], jobs=2, threads=2,
                         meanwhile=lambda lane: 1 / 0, progress=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_waiting_for_a_failed_background_training_says_so_and_the_failure_is_raised_after(small_store, tmp_path):
    bad = run_preset("smoke", ["train.max_steps=3", "train.batch_size=2"])
    answers = []
    with pytest.raises(RuntimeError, match="training broken into"):
        train_beside([TrainingJob("broken", bad, tmp_path / "no-world", tmp_path / "broken")], jobs=2, threads=2,
                     meanwhile=lambda lane: answers.append(lane.wait_for([tmp_path / "broken"])), progress=False)
    assert answers == [False]


def test_a_job_whose_dictionary_is_not_built_is_held_with_the_jobs_after_it_until_prepare_built_it(small_store, tmp_path):
    from causalvad.engine.dictionary_pipeline import build_dictionary_from_checkpoint
    from causalvad.reproduce.parallel_training import BackgroundTrainings

    train_stage(_cfg(0), small_store, tmp_path / "base", None, progress=False)
    dictionary = tmp_path / "dict.safetensors"
    scis = run_preset("smoke", ["train.max_steps=3", "train.batch_size=2", "scis.mode=idm"])
    jobs = [TrainingJob("first", _cfg(1), small_store, tmp_path / "first"),
            TrainingJob("scis", scis, small_store, tmp_path / "scis", dictionary),
            TrainingJob("after", _cfg(2), small_store, tmp_path / "after")]  # needs nothing, but keeps its place

    held = BackgroundTrainings(jobs, 1, 1, progress=False)
    try:
        assert [job.label for job in held.held] == ["scis", "after"]
        assert held.ended([tmp_path / "after"]) is None and not held.done()
        with pytest.raises(FileNotFoundError, match="training scis: its dictionary .*dict.safetensors was not built"):
            held.release()
    finally:
        held.stop()

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    seen = []

    def prepare():  # runs beside "first"; the held jobs have not started
        seen.append([(tmp_path / name).exists() for name in ("scis", "after")])
        build_dictionary_from_checkpoint(tmp_path / "base" / "last.pt", small_store, dictionary, [], progress=False)

    try:
        train_beside(jobs, jobs=2, threads=2, progress=False, prepare=prepare,
                     meanwhile=lambda lane: seen.append(lane.wait_for([tmp_path / "scis", tmp_path / "after"])))
    finally:
        torch.set_num_threads(before)
    assert seen == [[False, False], True]
    assert all((tmp_path / name / "summary.json").exists() for name in ("first", "scis", "after"))
    assert "mode: idm" in (tmp_path / "scis" / "config.yaml").read_text()
