"""A pairs folder knows the world it was drawn from (world/pairs_world.py): pairs.json records its
fingerprints, and audit refuses it against another world's --data."""

import json

import pytest

from causalvad.cli import main
from causalvad.config import apply_overrides
from causalvad.data.fingerprint import WorldMismatchError, world_fingerprint
from causalvad.world.config import world_preset
from causalvad.world.generate import generate_world
from causalvad.world.pairs import pairs_preset
from causalvad.world.pairs_store import generate_pairs
from causalvad.world.pairs_world import check_pairs_world, pairs_record


def _world(root, seed):
    cfg = apply_overrides(world_preset("smoke"), ["num_train=2", "samples_per_shard=2", "sensors=raster", f"seed={seed}"])
    generate_world(root, cfg, splits=["train"], progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def worlds_and_pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairs_world")
    w1, w2 = _world(root / "w1", 0), _world(root / "w2", 1)
    pcfg = apply_overrides(pairs_preset("smoke"), ["pairs=2", "pairs_per_shard=2"])
    generate_pairs(w1, root / "pairs", pcfg, interventions=["jaywalker"], workers=1, progress=False)
    return w1, w2, root / "pairs"


def test_pairs_json_records_its_world_and_its_own_fingerprint(worlds_and_pairs):
    w1, _, pairs = worlds_and_pairs
    summary = json.loads((pairs / "pairs.json").read_text())
    assert summary["world_fingerprint"] == world_fingerprint(w1)
    assert summary["pairs_fingerprint"] == world_fingerprint(pairs) == pairs_record(pairs)["pairs_fingerprint"]
    assert check_pairs_world(pairs, w1)["status"] == "match"


def test_pairs_of_another_world_are_refused_by_audit(worlds_and_pairs, tmp_path, capsys):
    w1, w2, pairs = worlds_and_pairs
    with pytest.raises(WorldMismatchError) as e:
        check_pairs_world(pairs, w2)
    assert str(pairs / "pairs.json") in str(e.value)
    assert world_fingerprint(w1) in str(e.value) and world_fingerprint(w2) in str(e.value)
    out = tmp_path / "AUDIT.json"
    assert main(["audit", "--checkpoint", "constant-velocity", "--data", str(w2), "--pairs", str(pairs),
                 "--out", str(out), "--quiet"]) == 1
    assert "different worlds" in capsys.readouterr().err
    assert not out.exists() and not out.with_suffix(".npz").exists()
    # agent-use checks the pairs before it loads the run
    assert main(["agent-use", "--checkpoint", str(tmp_path / "any-run"), "--data", str(w2), "--pairs", str(pairs),
                 "--out", str(tmp_path / "use.json"), "--quiet"]) == 1
    assert "different worlds" in capsys.readouterr().err and not (tmp_path / "use.json").exists()


def test_an_old_pairs_json_is_checked_by_its_world_config(worlds_and_pairs, tmp_path, capsys):
    w1, w2, pairs = worlds_and_pairs
    old = tmp_path / "old"
    old.mkdir()
    (old / "jaywalker").symlink_to(pairs / "jaywalker")
    summary = json.loads((pairs / "pairs.json").read_text())
    for key in ("world_fingerprint", "world_splits", "pairs_fingerprint"):
        summary.pop(key)
    (old / "pairs.json").write_text(json.dumps(summary))  # as written before fingerprints
    with pytest.raises(WorldMismatchError, match=r"field 'world_config' differs .* \(in seed\)"):
        check_pairs_world(old, w2)
    check = check_pairs_world(old, w1)
    assert check["status"] == "unrecorded" and check["world_config"] == "matches --data"
    assert "records no world fingerprint" in capsys.readouterr().err
