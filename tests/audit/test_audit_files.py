"""`causalvad audit --predictions DIR`: a planner known only by its predictions files, written here
in plain numpy as docs/external_planners.md shows, on a hand-made world and pair store."""

import numpy as np
import pytest
from audit_pairs import braking, with_crosswalk, write_pair_store
from sample_factory import write_store

from causalvad.audit.files import FILE_ONLY_REASON
from causalvad.audit.run import load_audit
from causalvad.cli import main
from causalvad.data.store import open_store

OFFSET_M = 0.7


@pytest.fixture(scope="module")
def world_pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("files")
    world = write_store(root / "world", {"train": 4, "val": 8})
    val = list(open_store(world, "val"))[:3]
    write_pair_store(root / "pairs", {"lead_braking": ("causal", [(s, braking(s)) for s in val]),
                                      "crosswalk_paint": ("spurious", [(s, with_crosswalk(s)) for s in val])})
    return world, root / "pairs"


def write_predictions(path, tokens, plans):
    """The minimal writer of the docs: two arrays, nothing of causalvad."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, token=np.array(tokens, dtype=np.str_), plan=np.asarray(plans, dtype=np.float64))


def expert_files(out, world, pairs, offset=0.0, reverse=False):
    """DIR with the expert's own futures as plans; ``offset`` (m, along x) on every crosswalk frame
    (the intervened arm of crosswalk_paint); ``reverse``: frames in reverse order (any order is fine)."""
    for root, split, path in ((world, "val", out / "val.npz"), (pairs, "lead_braking", out / "pairs" / "lead_braking.npz"),
                              (pairs, "crosswalk_paint", out / "pairs" / "crosswalk_paint.npz")):
        samples = list(open_store(root, split))[::-1 if reverse else 1]
        plans = np.stack([s.ego_future for s in samples]).astype(np.float64)
        crosswalk = np.array([(s.context or {}).get("arm") == "intervened" and split == "crosswalk_paint" for s in samples])
        plans[crosswalk, :, 0] += offset
        write_predictions(path, [s.token for s in samples], plans)
    return out


def _audit(tmp_path, predictions, world, pairs, *extra, status=0):
    out = tmp_path / "audit.json"
    assert main(["audit", "--predictions", str(predictions), "--data", str(world), "--pairs", str(pairs), "--out", str(out),
                 "--bootstrap", "50", "--quiet", *extra]) == status
    return load_audit(out) if status == 0 else None


def test_the_experts_own_futures_as_files_respond_like_the_expert(world_pairs, tmp_path, capsys):
    world, pairs = world_pairs
    audit = _audit(tmp_path, expert_files(tmp_path / "pred", world, pairs, reverse=True), world, pairs)
    s = audit.summary
    assert s["planner"]["kind"] == "file" and set(s["planner"]["files"]) == {"val.npz", "pairs/lead_braking.npz",
                                                                              "pairs/crosswalk_paint.npz"}
    assert s["pairs"]["lead_braking"]["response_ratio"]["value"] == pytest.approx(1.0)
    assert s["pairs"]["lead_braking"]["response_error"]["value"] == pytest.approx(0.0)
    assert s["pairs"]["crosswalk_paint"]["spurious_sensitivity"]["value"] == pytest.approx(0.0)
    assert s["events"]["val"]["num_frames"] == 8
    assert s["reliance"]["skipped"] == FILE_ONLY_REASON and s["mediation"]["skipped"] == FILE_ONLY_REASON
    assert "ego_velocity_zero" not in s["reliance"]
    printed = capsys.readouterr().out
    assert printed.count("not available for a file-only planner") == 2  # reliance and mediation, in the table


def test_an_offset_on_the_crosswalk_frames_is_the_sensitivity(world_pairs, tmp_path):
    world, pairs = world_pairs
    s = _audit(tmp_path, expert_files(tmp_path / "pred", world, pairs, offset=OFFSET_M), world, pairs).summary
    assert s["pairs"]["crosswalk_paint"]["spurious_sensitivity"]["value"] == pytest.approx(OFFSET_M)
    assert s["pairs"]["lead_braking"]["response_ratio"]["value"] == pytest.approx(1.0)  # the cause untouched


def test_the_file_audit_matches_the_expert_audit(world_pairs, tmp_path):
    world, pairs = world_pairs
    files = _audit(tmp_path, expert_files(tmp_path / "pred", world, pairs), world, pairs)
    out = tmp_path / "expert.json"
    assert main(["audit", "--checkpoint", "expert", "--data", str(world), "--pairs", str(pairs), "--out", str(out),
                 "--bootstrap", "50", "--quiet"]) == 0
    expert = load_audit(out)
    for key in ("events/val/l2", "pairs/lead_braking/response_error", "pairs/crosswalk_paint/plan_response"):
        np.testing.assert_allclose(files.arrays[key], expert.arrays[key])


def test_a_missing_or_partial_file_and_another_worlds_tokens_are_refused(world_pairs, tmp_path, capsys):
    world, pairs = world_pairs
    pred = expert_files(tmp_path / "pred", world, pairs)
    (pred / "pairs" / "crosswalk_paint.npz").unlink()
    _audit(tmp_path, pred, world, pairs, status=1)
    assert "no pairs/crosswalk_paint.npz for intervention 'crosswalk_paint'" in capsys.readouterr().err
    expert_files(pred, world, pairs)
    samples = list(open_store(world, "val"))
    write_predictions(pred / "val.npz", [s.token for s in samples[:-1]], [s.ego_future for s in samples[:-1]])
    _audit(tmp_path, pred, world, pairs, status=1)
    assert "covers 7 of the 8 frames of split 'val'" in capsys.readouterr().err
    other = write_store(tmp_path / "other", {"val": 8}, frames_per_scene=3)  # another world: its scenes cut elsewhere
    theirs = list(open_store(other, "val"))
    write_predictions(pred / "val.npz", [s.token for s in theirs], [s.ego_future for s in theirs])
    _audit(tmp_path, pred, world, pairs, status=1)
    assert "are not in split 'val'" in capsys.readouterr().err
    # the same token names from a world that differs (its speeds): refused by the world fingerprint
    twin = write_store(tmp_path / "twin", {"val": 8}, speed=lambda i: 9.0 + i)
    twins = list(open_store(twin, "val"))
    assert [s.token for s in twins] == [s.token for s in samples]
    from causalvad.data.fingerprint import record_arrays, world_record

    np.savez(pred / "val.npz", token=np.array([s.token for s in twins], dtype=np.str_),
             plan=np.stack([s.ego_future for s in twins]).astype(np.float64), **record_arrays(world_record(twin)))
    _audit(tmp_path, pred, world, pairs, status=1)
    err = capsys.readouterr().err
    assert "different worlds" in err and "predictions file" in err
    assert not (tmp_path / "audit.json").exists()  # nothing half-written


def test_predictions_and_checkpoint_are_one_or_the_other(world_pairs, tmp_path, capsys):
    world, _ = world_pairs
    with pytest.raises(SystemExit):
        main(["audit", "--predictions", str(tmp_path), "--checkpoint", "expert", "--data", str(world), "--out", str(tmp_path / "a.json")])
    assert "not allowed with argument" in capsys.readouterr().err
    assert main(["audit", "--predictions", str(tmp_path / "none"), "--data", str(world), "--out", str(tmp_path / "a.json"),
                 "--quiet"]) == 1
    assert "no such folder" in capsys.readouterr().err


def test_predict_out_dir_writes_the_contract_and_its_audit_is_the_runs(world_pairs, tmp_path):
    """`predict --out-dir DIR --pairs P` writes every file the audit reads; auditing DIR gives the
    run's own audit (events and pairs), less what needs the model itself."""
    world, pairs = world_pairs
    run = tmp_path / "run"
    assert main(["train", "--data", str(world), "--out", str(run), "--preset", "smoke", "--quiet", "train.batch_size=2",
                 "train.threads=1", "--max-steps", "1"]) == 0
    pred = tmp_path / "pred"
    assert main(["predict", "--checkpoint", str(run), "--data", str(world), "--pairs", str(pairs), "--out-dir", str(pred),
                 "--quiet"]) == 0
    assert sorted(str(p.relative_to(pred)) for p in pred.rglob("*.npz")) == ["pairs/crosswalk_paint.npz",
                                                                              "pairs/lead_braking.npz", "val.npz"]
    files = _audit(tmp_path, pred, world, pairs)
    out = tmp_path / "run.json"
    assert main(["audit", "--checkpoint", str(run), "--data", str(world), "--pairs", str(pairs), "--out", str(out),
                 "--bootstrap", "50", "--quiet"]) == 0
    model = load_audit(out)
    for key in ("events/val/l2", "pairs/lead_braking/response_error", "pairs/crosswalk_paint/plan_response"):
        np.testing.assert_allclose(files.arrays[key], model.arrays[key], atol=1e-5)
    assert "agents_swap" in model.summary["reliance"] and "agents_swap" not in files.summary["reliance"]
    assert main(["predict", "--checkpoint", str(run), "--data", str(world), "--pairs", str(pairs),
                 "--out", str(tmp_path / "p.npz"), "--quiet"]) == 1  # --pairs goes with --out-dir
    assert main(["predict", "--checkpoint", str(run), "--data", str(world), "--out-dir", str(tmp_path / "p"),
                 "--limit", "2", "--quiet"]) == 1  # the audit would refuse the partial files
