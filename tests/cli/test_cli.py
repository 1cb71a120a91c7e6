"""The command line end to end on a small hand-made store: train -> dictionary -> SCIS train -> evaluate."""

import json

import pytest
from sample_factory import write_store

from causalvad.cli import main
from causalvad.cli.main import build_parser

COMMON = ["--preset", "smoke", "--quiet", "train.batch_size=2", "train.threads=1"]


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"), {"train": 8, "val": 4})


COMMANDS = tuple(build_parser()._subparsers._group_actions[0].choices)


def test_the_commands_are_listed_in_pipeline_order():
    assert COMMANDS.index("generate") < COMMANDS.index("interventions") < COMMANDS.index("train") \
        < COMMANDS.index("predict") < COMMANDS.index("audit") < COMMANDS.index("drive") < COMMANDS.index("reproduce")
    assert {"fit-ego-mlp", "agent-use", "drive-compare", "export-nuscenes"} <= set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_explains_itself(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    assert "usage: causalvad " + command in capsys.readouterr().out


def test_unknown_override_key_is_an_error(store_dir, tmp_path, capsys):
    assert main(["train", "--data", str(store_dir), "--out", str(tmp_path / "run"), *COMMON, "train.no_such_key=1"]) == 1
    assert "unknown config key 'train.no_such_key'" in capsys.readouterr().err


def test_two_stage_pipeline_from_the_command_line(store_dir, tmp_path, capsys):
    vad, causal = tmp_path / "vad", tmp_path / "causal"
    dictionary = tmp_path / "dict.safetensors"
    assert main(["train", "--data", str(store_dir), "--out", str(vad), *COMMON, "--max-steps", "2"]) == 0
    assert main(["build-dictionary", "--checkpoint", str(vad), "--data", str(store_dir), "--out", str(dictionary),
                 "--k", "4,2,3", "--quiet"]) == 0
    assert main(["train", "--data", str(store_dir), "--out", str(causal), *COMMON, "--max-steps", "2",
                 "--scis", "both", "--dictionary", str(dictionary)]) == 0
    config = (causal / "config.yaml").read_text()
    assert "mode: both" in config and "- 4\n  - 2\n  - 3" in config
    # a dictionary cannot be used for building from a SCIS run, and widths must match
    assert main(["build-dictionary", "--checkpoint", str(causal), "--data", str(store_dir), "--out", str(tmp_path / "d2")]) == 1
    assert "scis.mode=none" in capsys.readouterr().err
    assert main(["train", "--data", str(store_dir), "--out", str(tmp_path / "wide"), *COMMON, "--max-steps", "1",
                 "--scis", "pdm", "--dictionary", str(dictionary), "model.embed_dim=48"]) == 1
    assert "field 'embed_dim' is 32 but the model's embedding width is 48" in capsys.readouterr().err
    metrics = tmp_path / "metrics.json"
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", str(causal), "--out", str(metrics), "--quiet"]) == 0
    result = json.loads(metrics.read_text())
    assert set(result["planning"]["L2"]) == {"1s", "2s", "3s", "avg"}
    assert result["protocol"] == "stp3" and result["num_frames"] == 4
    assert {"detection", "map", "motion"} <= set(result)
    # predictions of any planner can be scored
    preds = tmp_path / "preds.npz"
    assert main(["predict", "--checkpoint", str(vad), "--data", str(store_dir), "--split", "val", "--out", str(preds), "--quiet"]) == 0
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--predictions", str(preds), "--protocol", "uniad",
                 "--by", "intersection", "--out", str(metrics)]) == 0
    assert "protocol uniad" in capsys.readouterr().out
    by = json.loads(metrics.read_text())["planning_by"]["intersection"]
    assert {k: v["num_frames"] for k, v in by.items()} == {"True": 2, "False": 2}  # make_sample alternates it


def test_constant_velocity_baseline_is_exact_on_a_constant_speed_store(store_dir, tmp_path):
    metrics = tmp_path / "cv.json"
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", "constant-velocity", "--out", str(metrics)]) == 0
    result = json.loads(metrics.read_text())
    assert result["planning"]["L2"]["avg"] == pytest.approx(0.0, abs=1e-6)


def test_a_perturbed_evaluation_says_so_in_its_header(store_dir, capsys):
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", "constant-velocity", "--quiet"]) == 0
    assert "constant-velocity on val, clean inputs (" in capsys.readouterr().out
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", "constant-velocity", "--quiet",
                 "--perturb", "ego_velocity=0.5"]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "on val, perturbed ego_velocity=0.5 (" in head and "clean" not in head


def test_bad_predictions_file_is_named(store_dir, tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--predictions", str(bad)]) == 1
    assert "bad.npz" in capsys.readouterr().err


def test_fitting_the_ego_mlp_is_a_step_of_its_own(store_dir, capsys):
    """`fit-ego-mlp` writes the baseline's weights beside the store; `evaluate --checkpoint ego-mlp`
    scores that fit and leaves the file as it was."""
    assert main(["fit-ego-mlp", "--data", str(store_dir), "--seed", "1", "--quiet"]) == 0
    path = store_dir / "baselines" / "ego-mlp-seed1.pt"
    assert path.is_file() and str(path) in capsys.readouterr().out
    before = path.read_bytes()
    assert main(["evaluate", "--data", str(store_dir), "--split", "val", "--checkpoint", "ego-mlp", "--seed", "1", "--quiet"]) == 0
    assert path.read_bytes() == before and "L2 (m)" in capsys.readouterr().out


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_of_every_command_has_help(command):
    parser = build_parser()._subparsers._group_actions[0].choices[command]
    silent = [a.option_strings or [a.dest] for a in parser._actions if not a.help]
    assert silent == []


@pytest.mark.parametrize("argv, needle", [
    (["evaluate", "--data", "W", "--checkpoint", "constant-velocity", "--limit", "-1"], "argument --limit: -1 is below 0"),
    (["predict", "--checkpoint", "R", "--data", "W", "--out", "p.npz", "--batch-size", "0"], "argument --batch-size: 0 is below 1"),
    (["build-dictionary", "--checkpoint", "R", "--data", "W", "--out", "d.st", "--batch-size", "0"], "argument --batch-size"),
    (["audit", "--checkpoint", "expert", "--data", "W", "--out", "a.json", "--limit", "-2"], "argument --limit"),
    (["audit-compare", "--planner", "A=a.json", "--reference", "A", "--bootstrap", "0"], "argument --bootstrap: 0 is below 1"),
    (["drive-compare", "--planner", "A=a.json", "--reference", "A", "--bootstrap", "-5"], "argument --bootstrap"),
    (["drive", "--checkpoint", "expert", "--data", "W", "--out", "d.json", "--pdms-every", "-1"], "argument --pdms-every"),
    (["drive", "--checkpoint", "expert", "--data", "W", "--out", "d.json", "--video", "-1"], "argument --video"),
    (["drive", "--checkpoint", "expert", "--data", "W", "--out", "d.json", "--reactive", "--non-reactive"], "not allowed with"),
])
def test_a_bad_count_or_a_contradiction_is_a_usage_error_naming_the_option(argv, needle, capsys):
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["interventions", "--data", "W", "--out", "P", "--interventions", ","], "--interventions ',' names none"),
    (["train", "--data", "W", "--out", "R", "--preset", "smoke", "--dictionary", "d.safetensors"], "with scis.mode=none"),
])
def test_options_that_would_be_ignored_are_refused_before_any_work(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1 and needle in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("override, needle", [("model.embed_dim=-8", "model.embed_dim) is -8"),
                                              ("model.dropout=2.0", "model.dropout) is 2.0")])
def test_a_bad_model_value_is_named_before_any_data_is_read(override, needle, tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "no-world"), "--out", str(tmp_path / "run"), "--preset", "smoke", override]) == 1
    err = capsys.readouterr().err
    assert needle in err and "no-world" not in err and not (tmp_path / "run").exists()


def test_world_only_drive_options_are_refused_with_sim(tmp_path, capsys):
    for extra in (["--split", "train"], ["--inertia", "3"]):
        assert main(["drive", "--sim", "highway:merge-v0", "--checkpoint", "constant-velocity", "--data", str(tmp_path),
                     "--out", str(tmp_path / "d.json"), *extra]) == 1
        assert f"{extra[0]} drive the world's own routes" in capsys.readouterr().err


def test_agent_use_of_a_baseline_and_pairs_that_are_a_world_store_are_named(store_dir, capsys):
    assert main(["agent-use", "--checkpoint", "constant-velocity", "--data", str(store_dir)]) == 1
    assert "is a baseline: it has no planning sites" in capsys.readouterr().err
    assert main(["audit", "--checkpoint", "expert", "--data", str(store_dir), "--pairs", str(store_dir),
                 "--out", str(store_dir.parent / "a.json"), "--quiet"]) == 1
    assert "is a world store (it holds a train split), not a pairs folder" in capsys.readouterr().err


def test_the_interventions_table_names_its_response_a_max_over_steps():
    from causalvad.cli.world import MAX_RESPONSE_LABEL, pairs_table

    summary = {"interventions": {"jaywalker": {"kind": "causal", "pairs": 4, "attempts": 6,
                                               "expert_response_m": {"mean": 2.5, "min": 1.0, "max": 4.0},
                                               "dropped": {"weak_response": 2}}}}
    head, row = pairs_table(summary).splitlines()
    assert MAX_RESPONSE_LABEL in head and MAX_RESPONSE_LABEL.startswith("max expert response over steps (m)")
    assert row.startswith("jaywalker") and "2.500" in row and row.endswith("weak_response 2")


def test_world_stats_and_show_take_data_and_keep_the_positional_as_a_deprecated_alias(store_dir, tmp_path, capsys):
    png = tmp_path / "s.png"
    assert main(["show", "--data", str(store_dir), "--split", "val", "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG" and "deprecated" not in capsys.readouterr().err
    assert main(["show", str(store_dir), "--split", "val", "--out", str(png)]) == 0
    assert "deprecated; use --data" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["show", "--split", "val", "--out", str(png)])
    assert done.value.code == 2 and "--data" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["world-stats", "--data", str(store_dir), str(tmp_path)])
    assert done.value.code == 2 and "differ; give --data only" in capsys.readouterr().err
