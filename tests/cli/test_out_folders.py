"""Where a command may write (data/out_folder.py) and what it checks before it writes: --out into
another command's output, --out a file, debris left by a refused command, and the errors of
build-dictionary overrides and train --resume, each named as the user typed it."""

import json

import pytest
from sample_factory import write_store

from causalvad.cli import main
from causalvad.data.out_folder import check_out_folder, folder_kind

TRAIN = ["--preset", "smoke", "--quiet", "train.batch_size=2", "train.threads=1"]


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    root = tmp_path_factory.mktemp("places")
    store = write_store(root / "store", {"train": 8, "val": 4}, num_shards=2)
    run = root / "run"
    assert main(["train", "--data", str(store), "--out", str(run), *TRAIN, "--max-steps", "2"]) == 0
    pairs = root / "pairs"
    write_store(pairs, {"jaywalker": 4})
    (pairs / "pairs.json").write_text(json.dumps({"interventions": {"jaywalker": {"kind": "causal"}}}))
    return {"store": store, "run": run, "pairs": pairs, "root": root}


def _listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_each_kind_of_folder_is_recognised(places, tmp_path):
    assert folder_kind(places["store"]) == "world store"
    assert folder_kind(places["run"]) == "training run"
    assert folder_kind(places["pairs"]) == "pairs folder"
    assert folder_kind(tmp_path) is None and folder_kind(tmp_path / "absent") is None
    interrupted = tmp_path / "interrupted"  # an interventions run killed before its pairs.json
    from causalvad.data.store import StoreWriter

    StoreWriter(interrupted, "jaywalker", {"intervention": "jaywalker"}, num_shards=1)
    assert folder_kind(interrupted) == "pairs folder"
    check_out_folder(interrupted, "interventions", "a pairs folder", own="pairs folder")  # it resumes


@pytest.mark.parametrize("command", ["train", "interventions", "reproduce"])
@pytest.mark.parametrize("place", ["store", "run", "pairs"])
def test_out_into_another_commands_output_is_refused_before_anything_is_made(places, command, place, capsys):
    if command == "train" and place == "run":
        target = places["run"] / "inner"  # --out RUN itself resumes RUN; a folder inside it does not
    else:
        target = places[place] / "new"
    before = _listing(places["root"])
    argv = {"train": ["train", "--data", str(places["store"]), "--out", str(target), *TRAIN, "--max-steps", "1"],
            "interventions": ["interventions", "--data", str(places["store"]), "--out", str(target), "--quiet"],
            "reproduce": ["reproduce", "--preset", "smoke", "--out", str(target), "--quiet"]}[command]
    assert main(argv) == 1
    err = capsys.readouterr().err
    kind = {"store": "world store", "run": "training run", "pairs": "pairs folder"}[place]
    assert f"--out {target} lies inside the {kind}" in err
    assert _listing(places["root"]) == before


@pytest.mark.parametrize("command", ["train", "interventions", "reproduce"])
def test_out_a_file_is_named(places, tmp_path, command, capsys):
    out = tmp_path / "a-file"
    out.write_text("x")
    argv = {"train": ["train", "--data", str(places["store"]), "--out", str(out), *TRAIN],
            "interventions": ["interventions", "--data", str(places["store"]), "--out", str(out), "--quiet"],
            "reproduce": ["reproduce", "--preset", "smoke", "--out", str(out), "--quiet"]}[command]
    assert main(argv) == 1
    assert f"{command} --out {out} is a file" in capsys.readouterr().err
    assert out.read_text() == "x" and _listing(tmp_path) == ["a-file"]


def test_reproduce_with_a_bad_data_leaves_no_output_folder(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reproduce", "--preset", "smoke", "--out", str(out), "--data", str(tmp_path / "nowhere"), "--quiet"]) == 1
    assert "not a complete world store" in capsys.readouterr().err
    assert not out.exists()
    assert main(["reproduce", "--preset", "smoke", "--out", str(out), "--quiet", "model.nope=1"]) == 1
    assert "model.nope" in capsys.readouterr().err and not out.exists()


def test_audit_out_a_folder_leaves_no_arrays_beside_it(places, tmp_path, capsys):
    out = tmp_path / "ax"
    out.mkdir()
    assert main(["audit", "--checkpoint", "constant-velocity", "--data", str(places["store"]), "--splits", "val",
                 "--out", str(out), "--quiet"]) == 1
    assert f"--out {out} is a folder" in capsys.readouterr().err
    assert _listing(tmp_path) == ["ax"]  # no ax.npz


def test_build_dictionary_names_an_override_as_typed(places, tmp_path, capsys):
    out = tmp_path / "dict.safetensors"
    base = ["build-dictionary", "--checkpoint", str(places["run"]), "--data", str(places["store"]), "--out", str(out), "--quiet"]
    assert main([*base, "train.lr=1"]) == 1
    err = capsys.readouterr().err
    assert "'train.lr=1'" in err and "'train.lr' is not a scis.* key" in err and "scis.train" not in err
    assert main([*base, "colect=confident"]) == 1
    assert "build-dictionary override 'colect=confident'" in capsys.readouterr().err
    assert _listing(tmp_path) == []


def test_resume_compares_only_what_was_typed_with_the_saved_config(places, tmp_path, capsys):
    import shutil

    run = shutil.copytree(places["run"], tmp_path / "run")
    base = ["train", "--data", str(places["store"]), "--out", str(run), "--quiet", "--resume"]
    assert main([*base, "train.lr=1e-3"]) == 1
    err = capsys.readouterr().err
    assert "train.lr: saved 0.0002, now 0.001" in err
    assert "model." not in err  # the smoke run's model is not compared with a preset's defaults the user never typed
    assert main([*base, "--preset", "nano"]) == 1
    assert "--preset nano does not match" in capsys.readouterr().err
    assert main(["train", "--data", str(places["store"]), "--out", str(tmp_path / "none"), "--resume", "--quiet"]) == 1
    assert "holds no run to resume" in capsys.readouterr().err and not (tmp_path / "none").exists()
