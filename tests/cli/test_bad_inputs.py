"""The catalogue of bad inputs (issue 13): each one is a clear error from the command line.

Every case asserts the exit status, that the message names the file / field / flag at fault,
and that nothing half-written is left: no output the command should not have written, no
hidden ``.NAME.XXXX.tmp`` file, no ``.NAME.collect`` folder, and inputs left byte for byte.
"""

import json
import shutil
import signal

import numpy as np
import pytest
import torch
from sample_factory import make_sample

from causalvad.cli import main
from causalvad.data.store import StoreWriter
from causalvad.scis.dictionary import ConfounderDictionary, tensor_sha256

TRAIN = ["--preset", "smoke", "--quiet", "train.batch_size=2", "train.threads=1"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_inputs")
    store = root / "store"
    for split, n in (("train", 8), ("val", 4)):
        writer = StoreWriter(store, split, {"test": True}, num_shards=2)
        samples = [make_sample(i, scene=f"{split}-{i // 4}", speed=2.0 + i) for i in range(n)]
        writer.write_shard(0, samples[: n // 2])
        writer.write_shard(1, samples[n // 2:])
        writer.finish()
    vad, dictionary = root / "vad", root / "dict.safetensors"
    assert main(["train", "--data", str(store), "--out", str(vad), *TRAIN, "--max-steps", "2"]) == 0
    assert main(["build-dictionary", "--checkpoint", str(vad), "--data", str(store), "--out", str(dictionary),
                 "--k", "4,2,3", "--quiet"]) == 0
    return {"store": store, "vad": vad, "dict": dictionary}


def _copy_store(env, tmp):
    return shutil.copytree(env["store"], tmp / "store")


def _edit_manifest(store, split, edit):
    path = store / split / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


def _predictions(env, tmp, tokens):
    path = tmp / "preds.npz"
    np.savez(path, token=np.array(tokens, dtype=np.str_), plan=np.zeros((len(tokens), 6, 2)))
    return path


VAL_TOKENS = [f"val-{i // 4}-{i:03d}" for i in range(4)]


def _dictionary_bytes_flipped(env, tmp):
    data = bytearray(env["dict"].read_bytes())
    data[-6] ^= 0x5A  # inside Z_a's float data, past the header
    bad = tmp / "flipped.safetensors"
    bad.write_bytes(bytes(data))
    return bad


def _dictionary_with_nan(env, tmp):
    from safetensors.torch import save

    good = ConfounderDictionary.load(env["dict"])
    tensors = {"Z_o": good.Z_o.clone(), "Z_m": good.Z_m.clone(), "Z_a": good.Z_a.clone()}
    tensors["Z_m"][0, 0] = float("nan")
    meta = {**good.metadata(), "tensor_sha256": tensor_sha256(tensors)}  # a consistent hash: the NaN check must catch it
    bad = tmp / "nan.safetensors"
    bad.write_bytes(save(tensors, metadata=meta))
    return bad


def _resume_with_replaced_dictionary(env, tmp):
    dictionary = tmp / "d.safetensors"
    shutil.copyfile(env["dict"], dictionary)
    run = tmp / "causal"
    assert main(["train", "--data", str(env["store"]), "--out", str(run), *TRAIN, "--max-steps", "1",
                 "--scis", "both", "--dictionary", str(dictionary)]) == 0
    (run / "summary.json").unlink()  # as if interrupted after its last checkpoint
    other = ConfounderDictionary.load(env["dict"])
    other.Z_o = other.Z_o + 1.0
    other.save(dictionary)  # the file the run recorded is replaced in place
    return ["train", "--data", str(env["store"]), "--out", str(run), "--resume", "--quiet"], run


def _bad_cases():
    """name -> function(env, tmp) -> dict(argv, needles, absent=[paths], unchanged=[paths], code=1)."""
    s = lambda e: str(e["store"])  # noqa: E731
    cases = {
        # --- the seven silent failures -------------------------------------------------------
        "1 negative batch size": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "train.batch_size=-2"],
            needles=["train.batch_size", "-2", "positive"], absent=[t / "run"]),
        "2 dictionary bytes flipped": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "--scis", "both",
                  "--dictionary", str(_dictionary_bytes_flipped(e, t))],
            needles=["flipped.safetensors", "tensor_sha256"], absent=[t / "run"]),
        "4a predictions cover 2 of 4 frames": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--predictions", str(_predictions(e, t, VAL_TOKENS[:2])), "--out", str(t / "m.json")],
            needles=["preds.npz", "'token'", "2 of the 4", "--allow-partial"], absent=[t / "m.json"]),
        "4b predictions repeat a token": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--predictions", str(_predictions(e, t, VAL_TOKENS + VAL_TOKENS[:1])),
                  "--out", str(t / "m.json")],
            needles=["preds.npz", "'token'", "repeats", VAL_TOKENS[0]], absent=[t / "m.json"]),
        "4c manifest count lowered": lambda e, t: dict(
            argv=["evaluate", "--data", str(_lowered(e, t)), "--checkpoint", "constant-velocity", "--out", str(t / "m.json")],
            needles=["shard-00001.npz", "manifest.json", "num_samples"], absent=[t / "m.json"]),
        "6 manifest count raised": lambda e, t: dict(
            argv=["evaluate", "--data", str(_raised(e, t)), "--checkpoint", "constant-velocity", "--out", str(t / "m.json")],
            needles=["shard-00000.npz", "manifest.json", "num_samples"], absent=[t / "m.json"]),
        "7a negative max steps": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "--max-steps", "-3"],
            needles=["--max-steps", "-3"], absent=[t / "run"]),
        "7b checkpoint every 0 steps": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "train.checkpoint_every_steps=0"],
            needles=["train.checkpoint_every_steps", "positive"], absent=[t / "run"]),
        "7c zero epochs": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "--epochs", "0"],
            needles=["--epochs", "0"], absent=[t / "run"]),
        "7d zero epochs as a key": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "train.max_steps=0", "train.epochs=0"],
            needles=["train.epochs", "--epochs"], absent=[t / "run"]),
        # --- weak errors made clear ------------------------------------------------------------
        "manifest deleted": lambda e, t: dict(
            argv=["world-stats", "--data", str(_without_manifest(e, t))],
            needles=["val/manifest.json", "does not exist", "generate"]),
        "a file as the store": lambda e, t: dict(
            argv=["train", "--data", str(_a_file(t)), "--out", str(t / "run"), *TRAIN],
            needles=["afile", "is a file", "store folder"], absent=[t / "run"]),
        "negative --seed": lambda e, t: dict(
            argv=["generate", "--out", str(t / "world"), "--preset", "smoke", "--seed", "-5"],
            needles=["--seed", "-5"], absent=[t / "world"]),
        "negative seed as a key": lambda e, t: dict(
            argv=["generate", "--out", str(t / "world"), "--preset", "smoke", "seed=-5"],
            needles=["seed", "-5"], absent=[t / "world"]),
        "generate into a run folder": lambda e, t: dict(
            argv=["generate", "--out", str(e["vad"]), "--preset", "smoke", "--workers", "1"],
            needles=[str(e["vad"]), "training run folder"], absent=[e["vad"] / "train", e["vad"] / "val"],
            unchanged=[e["vad"] / "last.pt", e["vad"] / "config.yaml"]),
        "huge lr diverges": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "train.lr=1e12", "train.warmup_steps=0"],
            needles=["NaN or inf", "train.lr", "step"], absent=[t / "run" / "last.pt", t / "run" / "best.pt"]),
        "random bytes as a checkpoint": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--checkpoint", str(_random_file(t, "random.pt")), "--out", str(t / "m.json")],
            needles=["random.pt", "not a causalvad checkpoint"], absent=[t / "m.json"]),
        "explicit scis.k differs from the dictionary": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "--scis", "both", "--dictionary", str(e["dict"]),
                  "scis.k=[5,5,5]"],
            needles=["dict.safetensors", "'k'", "scis.k"], absent=[t / "run"]),
        "NaN in a dictionary": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "--scis", "pdm",
                  "--dictionary", str(_dictionary_with_nan(e, t))],
            needles=["nan.safetensors", "Z_m", "NaN"], absent=[t / "run"]),
        "--perturb ego_velocity=abc": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--checkpoint", "constant-velocity", "--perturb", "ego_velocity=abc"],
            needles=["--perturb", "'abc'", "ego_velocity=FACTOR"]),
        "--perturb ego_velocity=nan": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--checkpoint", "constant-velocity", "--perturb", "ego_velocity=nan"],
            needles=["--perturb", "finite"]),
        "--context-noise agent=-1": lambda e, t: dict(
            argv=["evaluate", "--data", s(e), "--checkpoint", str(e["vad"]), "--context-noise", "agent=-1"],
            needles=["--context-noise", "negative"]),
        "show --index 999": lambda e, t: dict(
            argv=["show", "--data", s(e), "--split", "val", "--index", "999", "--out", str(t / "x.png")],
            needles=["--index 999", "4 samples"], absent=[t / "x.png"]),
        "build-dictionary --out a folder": lambda e, t: dict(
            argv=["build-dictionary", "--checkpoint", str(e["vad"]), "--data", s(e), "--out", str(t), "--quiet"],
            needles=["--out", "is a folder"]),
        "empty override key": lambda e, t: dict(
            argv=["train", "--data", s(e), "--out", str(t / "run"), *TRAIN, "train.=3"],
            needles=["train.=3", "empty key"], absent=[t / "run"]),
    }
    return cases


def _lowered(env, tmp):
    store = _copy_store(env, tmp)

    def lower(m):
        m["shards"]["1"]["num_samples"] -= 1
        m["num_samples"] -= 1
    _edit_manifest(store, "val", lower)
    return store


def _raised(env, tmp):
    store = _copy_store(env, tmp)

    def raise_(m):
        m["shards"]["0"]["num_samples"] += 3
        m["num_samples"] += 3
    _edit_manifest(store, "val", raise_)
    return store


def _without_manifest(env, tmp):
    store = _copy_store(env, tmp)
    (store / "val" / "manifest.json").unlink()
    return store


def _a_file(tmp):
    path = tmp / "afile"
    path.write_text("not a store\n")
    return path


def _random_file(tmp, name):
    path = tmp / name
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    return path


CASES = _bad_cases()


def _leftovers(*roots):
    found = []
    for root in roots:
        if root.exists():
            found += [p for p in root.rglob(".*.tmp")] + [p for p in root.rglob(".*.collect")]
    return found


def _timeout(signum, frame):
    raise TimeoutError("the command did not stop within 60 s (batch_size=-2 once looped forever)")


def _check(env, tmp_path, capsys, spec):
    unchanged = {p: p.read_bytes() for p in spec.get("unchanged", [])}
    capsys.readouterr()
    previous = signal.signal(signal.SIGALRM, _timeout)
    signal.alarm(60)
    try:
        code = main(spec["argv"])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    err = capsys.readouterr().err
    assert code == spec.get("code", 1), err
    for needle in spec["needles"]:
        assert needle in err, f"{needle!r} not in: {err}"
    assert "Traceback" not in err and "weights_only" not in err
    for path in spec.get("absent", []):
        assert not path.exists(), f"{path} was written"
    for path, data in unchanged.items():
        assert path.read_bytes() == data, f"{path} changed"
    assert _leftovers(tmp_path, env["vad"], env["store"]) == []


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_a_clear_error(name, env, tmp_path, capsys):
    _check(env, tmp_path, capsys, CASES[name](env, tmp_path))


def test_3_resume_with_a_replaced_dictionary_is_refused(env, tmp_path, capsys):
    argv, run = _resume_with_replaced_dictionary(env, tmp_path)
    _check(env, tmp_path, capsys, dict(argv=argv, needles=["d.safetensors", "dictionary.sha256", "original file"],
                                       absent=[run / "summary.json"], unchanged=[run / "last.pt", run / "log.jsonl"]))


def test_partial_predictions_with_allow_partial_record_their_coverage(env, tmp_path, capsys):
    metrics = tmp_path / "m.json"
    preds = _predictions(env, tmp_path, VAL_TOKENS[1:3])
    assert main(["evaluate", "--data", str(env["store"]), "--predictions", str(preds), "--allow-partial", "--out", str(metrics)]) == 0
    assert "PARTIAL: 2 of 4 frames (50.0 %)" in capsys.readouterr().out
    result = json.loads(metrics.read_text())
    assert result["coverage"] == {"frames_predicted": 2, "frames_in_split": 4, "frames_expected": 4, "fraction": 0.5, "partial": True}
    assert result["num_frames"] == 2


def test_complete_predictions_record_full_coverage(env, tmp_path):
    metrics = tmp_path / "m.json"
    preds = _predictions(env, tmp_path, VAL_TOKENS[::-1])  # any order
    assert main(["evaluate", "--data", str(env["store"]), "--predictions", str(preds), "--out", str(metrics)]) == 0
    coverage = json.loads(metrics.read_text())["coverage"]
    assert coverage["fraction"] == 1.0 and coverage["partial"] is False


def test_readme_lr_example_is_a_float(env, tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--data", str(env["store"]), "--out", str(run), *TRAIN, "--max-steps", "1", "train.lr=1e-4"]) == 0
    assert "lr: 0.0001\n" in (run / "config.yaml").read_text()


def test_rerunning_the_same_command_resumes_an_interrupted_run(env, tmp_path, capsys):
    """Kill at step 2 of 4 (mid-epoch), rerun the identical command: the result is the uninterrupted run's."""
    import causalvad.engine.train as engine_train

    cmd = lambda out: ["train", "--data", str(env["store"]), "--out", str(out), *TRAIN, "--max-steps", "4",  # noqa: E731
                       "train.checkpoint_every_steps=1", "model.dropout=0.1"]
    assert main(cmd(tmp_path / "full")) == 0
    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        if state["step"] == 2:
            raise KeyboardInterrupt

    engine_train.save_checkpoint = save_then_die
    try:
        with pytest.raises(KeyboardInterrupt):
            main(cmd(tmp_path / "part"))
    finally:
        engine_train.save_checkpoint = real_save
    (tmp_path / "part" / ".last.pt.stale.tmp").write_bytes(b"half")  # what a kill mid-write leaves
    capsys.readouterr()
    assert main(cmd(tmp_path / "part")) == 0
    assert "interrupted at step 2: resuming it" in capsys.readouterr().err
    assert not (tmp_path / "part" / ".last.pt.stale.tmp").exists()
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "part" / "last.pt", weights_only=True)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert torch.equal(a["rng"], b["rng"])
    assert all(torch.equal(x, y) for x, y in zip(_tensors(a["optimizer"]), _tensors(b["optimizer"])))
    assert a["selection"] == b["selection"]  # select_on=none: no selected checkpoint (tests/test_checkpoint_protocol.py)
    assert not any((tmp_path / run / name).exists() for run in ("full", "part") for name in ("best.pt", "selected.pt"))
    assert _log(tmp_path / "full") == _log(tmp_path / "part")
    # the same options after --resume are accepted; a changed one is refused and named
    assert main([*cmd(tmp_path / "part"), "--resume"]) == 0
    assert main([*cmd(tmp_path / "part"), "--resume", "train.lr=1e-3"]) == 1
    assert "train.lr: saved 0.0002, now 0.001" in capsys.readouterr().err


def _tensors(tree):
    if torch.is_tensor(tree):
        return [tree]
    if isinstance(tree, dict):
        return [t for k in sorted(tree, key=str) for t in _tensors(tree[k])]
    if isinstance(tree, (list, tuple)):
        return [t for v in tree for t in _tensors(v)]
    return []


def _log(run):
    """log.jsonl records without their timings."""
    return [{k: v for k, v in json.loads(line).items() if k != "samples_per_s"} for line in (run / "log.jsonl").read_text().splitlines()]


def test_an_interrupted_run_with_other_options_is_not_mixed(env, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--data", str(env["store"]), "--out", str(run), *TRAIN, "--max-steps", "1"]) == 0
    (run / "summary.json").unlink()
    before = (run / "last.pt").read_bytes()
    assert main(["train", "--data", str(env["store"]), "--out", str(run), *TRAIN, "--max-steps", "1", "train.seed=7"]) == 1
    assert "interrupted run with another config (train.seed: saved 0, now 7)" in capsys.readouterr().err
    assert (run / "last.pt").read_bytes() == before


def test_an_interrupted_dictionary_build_is_cleaned_up(env, tmp_path):
    out = tmp_path / "d.safetensors"
    (tmp_path / ".d.safetensors.collect").mkdir()
    (tmp_path / ".d.safetensors.collect" / "objects.f32").write_bytes(b"\0" * 64)
    (tmp_path / ".d.safetensors.x1y2.tmp").write_bytes(b"half")
    assert main(["build-dictionary", "--checkpoint", str(env["vad"]), "--data", str(env["store"]), "--out", str(out),
                 "--k", "2,2,2", "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.safetensors"]


def test_the_dictionary_stays_frozen_through_training_and_in_the_checkpoint(env, tmp_path):
    run = tmp_path / "causal"
    assert main(["train", "--data", str(env["store"]), "--out", str(run), *TRAIN, "--max-steps", "2", "train.lr=1e-2",
                 "train.warmup_steps=0", "--scis", "both", "--dictionary", str(env["dict"])]) == 0
    state = torch.load(run / "last.pt", weights_only=True)
    d = ConfounderDictionary.load(env["dict"])
    sites = {"detection_logits": d.Z_o, "map_logits": d.Z_m, "objects_before_motion": d.Z_m,
             "map_before_motion": d.Z_o, "agents_before_planning": d.Z_m, "map_before_planning": d.Z_a}
    for site, Z in sites.items():
        assert torch.equal(state["model"][f"sites.{site}.dictionary"], Z), site
    # the learnable PDM/IDM weights did move (so the buffers stayed put by design, not by a zero lr),
    # and no dictionary is a parameter the optimiser could reach
    from causalvad.engine.run_config import load_run_config
    from causalvad.engine.build import build_model

    torch.manual_seed(0)
    initial = build_model(load_run_config(run / "config.yaml"), d)
    learned = {k: v for k, v in initial.named_parameters() if k.startswith("sites.")}
    assert learned and any(not torch.equal(v.detach(), state["model"][k]) for k, v in learned.items())
    assert not [k for k, _ in initial.named_parameters() if k.endswith("dictionary")]


@pytest.mark.parametrize("target", ["checkpoint", "shard"])
def test_disk_full_names_the_file_and_leaves_no_temp_file(env, tmp_path, capsys, monkeypatch, target):
    import errno

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    def torch_full(*args, **kwargs):  # what torch.save raises on a full disk: a RuntimeError, not an OSError
        raise RuntimeError("[enforce fail at inline_container.cc:778] . PytorchStreamWriter failed writing file data/3: "
                           "file write failed")

    if target == "checkpoint":
        monkeypatch.setattr("causalvad.engine.checkpoint.torch.save", torch_full)
        argv = ["train", "--data", str(env["store"]), "--out", str(tmp_path / "run"), *TRAIN, "--max-steps", "2"]
        needles = ["cannot write checkpoint", "last.pt", "file write failed"]
    else:
        monkeypatch.setattr("causalvad.data.store.np.lib.format.write_array", full)
        argv = ["generate", "--out", str(tmp_path / "world"), "--preset", "smoke", "--workers", "1", "--splits", "val"]
        needles = ["cannot write shard", "shard-00000.npz", "No space left on device"]
    _check(env, tmp_path, capsys, dict(argv=argv, needles=needles, absent=[tmp_path / "run" / "last.pt",
                                                                         tmp_path / "world" / "val" / "shard-00000.npz"]))
