"""--threads (causalvad/threads.py): the default honours OMP_NUM_THREADS, the CPU affinity and a
cgroup quota; bad values are named; a command sets torch's threads before it runs; a run
config's non-zero train.threads wins over --threads for train."""

import os

import pytest
import torch
from sample_factory import write_store

import causalvad.threads as threads
from causalvad.cli import main
from causalvad.cli.main import build_parser


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture
def no_cgroup(monkeypatch, tmp_path):
    monkeypatch.setattr(threads, "CGROUP_CPU_MAX", tmp_path / "no-cpu.max")


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"), {"train": 4, "val": 4})


@pytest.mark.parametrize("value, expected", [("3", 3), ("1", 1), ("4,2", 4), (" 2 ", 2)])
def test_default_is_omp_num_threads_when_set(value, expected, monkeypatch, no_cgroup):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5}, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert threads.default_threads() == expected


@pytest.mark.parametrize("value", [None, "", "0", "-2", "many"])
def test_default_without_a_usable_omp_num_threads_is_the_affinity(value, monkeypatch, no_cgroup):
    if value is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", value)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 2, 5}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert threads.default_threads() == 3


def test_without_affinity_the_cpu_count(monkeypatch, no_cgroup):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 5)
    assert threads.default_threads() == 5
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert threads.default_threads() == 1


def test_a_cgroup_quota_lowers_the_cores(monkeypatch, tmp_path):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)), raising=False)
    quota = tmp_path / "cpu.max"
    quota.write_text("150000 100000\n")  # docker --cpus 1.5
    assert threads.available_cores(quota) == 2
    quota.write_text("max 100000\n")
    assert threads.available_cores(quota) == 16
    quota.write_text("garbage")
    assert threads.available_cores(quota) == 16


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5", ""])
def test_a_bad_value_is_an_error_naming_threads(value, capsys):
    with pytest.raises(SystemExit) as done:
        main(["profile", "--preset", "smoke", f"--threads={value}"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "--threads" in err and "expected a positive integer" in err
    with pytest.raises(ValueError, match="--threads"):
        threads.apply_threads(0)


# The commands that run torch work (each registers itself with torch=True; this list is the check).
TORCH_COMMANDS = ("train", "predict", "build-dictionary", "profile", "fit-ego-mlp", "evaluate", "reproduce", "audit", "agent-use",
                  "drive", "score-rollout")


def test_torch_commands_take_threads_and_others_do_not(capsys):
    commands = build_parser()._subparsers._group_actions[0].choices
    declared = {name for name, p in commands.items() if p.get_default("torch_threads")}
    assert declared == set(TORCH_COMMANDS)
    for command in commands:
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert ("--threads N" in capsys.readouterr().out) == (command in TORCH_COMMANDS), command


def test_a_command_with_threads_1_runs_on_one_thread(store_dir, tmp_path, restore_threads, capsys):
    torch.set_num_threads(2)
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", "constant-velocity",
                 "--quiet", "--threads", "1"]) == 0
    assert torch.get_num_threads() == 1
    assert "L2 (m)" in capsys.readouterr().out


def test_apply_threads_survives_a_started_interop_pool(monkeypatch, restore_threads):
    torch.ones(64, 64) @ torch.ones(64, 64)  # parallel work has run: set_num_interop_threads would raise
    monkeypatch.setattr(threads, "_interop_set", False)
    assert threads.apply_threads(1) == 1 and torch.get_num_threads() == 1
    assert threads.apply_threads(2) == 2 and torch.get_num_threads() == 2  # a second call: intra-op only


def test_train_threads_in_the_run_config_wins_over_the_flag(store_dir, tmp_path, restore_threads, capsys):
    assert main(["train", "--data", str(store_dir), "--out", str(tmp_path / "run"), "--preset", "smoke", "--quiet",
                 "--max-steps", "1", "train.batch_size=2", "train.threads=1", "--threads", "2"]) == 0
    assert torch.get_num_threads() == 1
