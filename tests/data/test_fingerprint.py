"""World fingerprints (data/fingerprint.py) on hand-made stores, and the checks where a derived
file meets --data (evaluate) or other files (audit-compare, drive-compare)."""

import json

import numpy as np
import pytest
from sample_factory import write_store

from causalvad.audit.compare import check_audits_comparable
from causalvad.cli import main
from causalvad.data.fingerprint import (
    WorldMismatchError,
    check_same_records,
    check_same_world,
    split_fingerprints,
    world_fingerprint,
    world_record,
)
from causalvad.data.store import StoreWriter, open_store
from causalvad.engine.inference import save_predictions


def test_the_fingerprint_is_stable_order_free_and_changes_with_any_shard(tmp_path):
    a = write_store(tmp_path / "a", {"train": 4, "val": 4})
    b = write_store(tmp_path / "b", {"val": 4, "train": 4})  # the same splits written in the other order
    assert world_fingerprint(a) == world_fingerprint(b) == world_fingerprint(a)
    assert len(world_fingerprint(a)) == 64
    other = write_store(tmp_path / "c", {"train": 4, "val": 4}, speed=lambda i: 9.0)  # same tokens, other samples
    assert world_fingerprint(other) != world_fingerprint(a)
    assert split_fingerprints(other)["train"] != split_fingerprints(a)["train"]


def test_an_incomplete_split_is_left_out_and_a_new_split_keeps_the_world(tmp_path):
    root = write_store(tmp_path / "w", {"val": 4})
    before = world_record(root)
    StoreWriter(root, "train", {"test": True}, num_shards=2)  # a generation under way: no shard finished
    assert world_record(root) == before
    write_store(root, {"cf_cut_in": 4})  # the world gains a split later (generate --splits)
    after = world_record(root)
    assert after["world_fingerprint"] != before["world_fingerprint"]
    assert check_same_world(before, "PRED.npz", root)["status"] == "match"  # its val split is unchanged


def test_a_mismatch_names_both_files_and_both_fingerprints(tmp_path, capsys):
    w1 = write_store(tmp_path / "w1", {"val": 4})
    w2 = write_store(tmp_path / "w2", {"val": 4}, speed=lambda i: 9.0)
    with pytest.raises(WorldMismatchError) as e:
        check_same_world(world_record(w2), "PRED.npz", w1)
    message = str(e.value)
    assert "PRED.npz" in message and str(w1) in message
    assert world_fingerprint(w1) in message and world_fingerprint(w2) in message
    allowed = check_same_world(world_record(w2), "PRED.npz", w1, allow_mismatch=True)
    assert allowed["status"] == "mismatch allowed" and allowed["file_fingerprint"] == world_fingerprint(w2)
    unrecorded = check_same_world(None, "OLD.npz", w1)
    assert unrecorded["status"] == "unrecorded" and "regenerate" in unrecorded["warning"]
    assert "OLD.npz records no world fingerprint" in capsys.readouterr().err


def _predictions(tmp_path, world, record):
    store = open_store(world, "val")
    path = tmp_path / "pred.npz"
    save_predictions(path, {"token": np.array([s.token for s in store]), "plan": np.stack([s.ego_future for s in store])},
                     world=record)
    return path


def test_evaluate_refuses_predictions_made_on_another_world(tmp_path, capsys):
    w1 = write_store(tmp_path / "w1", {"val": 4})
    w2 = write_store(tmp_path / "w2", {"val": 4}, speed=lambda i: 9.0)  # same token names as w1
    pred = _predictions(tmp_path, w2, world_record(w2))
    out = tmp_path / "m.json"
    assert main(["evaluate", "--data", str(w1), "--predictions", str(pred), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"predictions file {pred}" in err and world_fingerprint(w1) in err and world_fingerprint(w2) in err
    assert not out.exists()
    assert main(["evaluate", "--data", str(w2), "--predictions", str(pred), "--out", str(out), "--quiet"]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["world_fingerprint"] == world_fingerprint(w2) and metrics["world_check"]["status"] == "match"


def test_evaluate_accepts_a_file_without_a_fingerprint_and_records_the_warning(tmp_path, capsys):
    world = write_store(tmp_path / "w", {"val": 4})
    pred = _predictions(tmp_path, world, None)  # as a planner outside the package writes it
    out = tmp_path / "m.json"
    assert main(["evaluate", "--data", str(world), "--predictions", str(pred), "--out", str(out), "--quiet"]) == 0
    assert "records no world fingerprint" in capsys.readouterr().err
    assert json.loads(out.read_text())["world_check"]["status"] == "unrecorded"


def test_compared_files_must_share_a_world_unless_allowed(capsys):
    a = {"world_fingerprint": "a" * 64, "world_splits": {"val": "1"}}
    b = {"world_fingerprint": "b" * 64, "world_splits": {"val": "2"}}
    assert check_same_records({"x.json": a, "y.json": dict(a)})["status"] == "match"
    with pytest.raises(WorldMismatchError, match=r"x\.json was made on world a{64} but z\.json on world b{64}"):
        check_same_records({"x.json": a, "z.json": b})
    assert check_same_records({"x.json": a, "z.json": b}, allow_mismatch=True)["status"] == "mismatch allowed"
    assert check_same_records({"x.json": a, "old.json": None})["unrecorded"] == ["old.json"]


def test_audits_on_different_pairs_sets_are_not_compared():
    """The same pair_ids in two pairs folders are different pairs: pairing them gave a jaywalker
    difference of 0.461 where matching pairs give 0."""
    world = {"world_fingerprint": "w" * 64, "world_splits": {"val": "v"}}
    one = {**world, "pairs_dir": "P1", "pairs_fingerprint": "1" * 64}
    two = {**world, "pairs_dir": "P2", "pairs_fingerprint": "2" * 64}
    assert check_audits_comparable({"a.json": one, "b.json": dict(one)})["pairs"]["status"] == "match"
    with pytest.raises(WorldMismatchError, match="pairs set"):
        check_audits_comparable({"a.json": one, "b.json": two})
    checks = check_audits_comparable({"a.json": one, "b.json": two}, allow_mismatch=True)
    assert checks["pairs"]["status"] == "mismatch allowed" and checks["world"]["status"] == "match"
    with pytest.raises(WorldMismatchError, match="world"):
        check_audits_comparable({"a.json": one, "c.json": {**one, "world_fingerprint": "x" * 64, "world_splits": {"val": "x"}}})


def test_drive_compare_refuses_runs_on_different_worlds(tmp_path, capsys):
    route = {"name": "r0", "ds": 50.0, "rc": 0.5, "success": False, "infractions": []}
    base = {"split": "val", "world_seed": 0, "reactive": False, "perturb": None, "replan_hz": 2.0, "pdms_every_s": 2.0,
            "routes": [route]}
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({**base, "world_fingerprint": "a" * 64, "world_splits": {"val": "1"}}))
    b.write_text(json.dumps({**base, "world_fingerprint": "b" * 64, "world_splits": {"val": "2"}}))
    out = tmp_path / "cmp.json"
    args = ["drive-compare", "--reference", "A", "--planner", f"A={a}", "--planner", f"B={b}", "--bootstrap", "50",
            "--out", str(out)]
    assert main(args) == 1
    assert f"{a} was made on world {'a' * 64} but {b} on world {'b' * 64}" in capsys.readouterr().err
    assert main([*args, "--allow-mismatch"]) == 0
    assert json.loads(out.read_text())["world_check"]["status"] == "mismatch allowed"
