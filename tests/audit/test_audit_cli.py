"""`causalvad audit` end to end on a smoke world and a hand-made pair store; compare_audits and its figure."""

import json

import numpy as np
import pytest
import torch
from audit_pairs import braking, smoke_world_and_run, with_crosswalk, write_pair_store

from causalvad.audit.compare import compare_audits, format_comparison
from causalvad.audit.figure import audit_figure
from causalvad.audit.run import load_audit
from causalvad.cli import main
from causalvad.data.fingerprint import world_fingerprint
from causalvad.data.store import open_store
from causalvad.world.config import COUNTERFACTUAL_SPLITS


@pytest.fixture(scope="module")
def world_run_pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("audit")
    world, run = smoke_world_and_run(root)
    val = list(open_store(world, "val"))[:4]
    write_pair_store(root / "pairs", {"lead_braking": ("causal", [(s, braking(s)) for s in val]),
                                      "crosswalk_paint": ("spurious", [(s, with_crosswalk(s)) for s in val])})
    return world, run, root / "pairs"


def _audit(tmp_path, name, checkpoint, world, pairs, *extra):
    out = tmp_path / f"{name}.json"
    assert main(["audit", "--checkpoint", str(checkpoint), "--data", str(world), "--pairs", str(pairs),
                 "--out", str(out), "--bootstrap", "200", "--quiet", *extra]) == 0
    return out


def test_the_audit_of_a_run_writes_json_arrays_and_figure(world_run_pairs, tmp_path, capsys):
    world, run, pairs = world_run_pairs
    out = _audit(tmp_path, "vad", run, world, pairs, "--by", "intersection", "--figure", str(tmp_path / "vad.png"))
    printed = capsys.readouterr().out
    assert "lead_braking" in printed and "agents_swap" in printed and "wrote" in printed
    summary = json.loads(out.read_text())
    assert summary["planner"]["checkpoint_file"].endswith("last.pt") and summary["planner"]["kind"] == "model"
    assert set(summary["events"]) == {"val", *COUNTERFACTUAL_SPLITS}
    val = summary["events"]["val"]
    assert val["num_frames"] == 12 and set(val["by"]["intersection"]) <= {"True", "False"}
    for metric in ("brake_recall", "false_brake_rate", "balanced_event_score", "keyframe_l2"):
        assert set(val[metric]) == {"value", "ci", "frames", "replicates"}
    assert summary["pairs"]["lead_braking"]["kind"] == "causal" and summary["pairs"]["lead_braking"]["num_pairs"] == 4
    assert "spurious_sensitivity" in summary["pairs"]["crosswalk_paint"]
    assert {"agents_swap", "agents_zero", "map_swap", "map_zero", "ego_velocity_zero"} <= set(summary["reliance"])
    # the world and the pairs set it was made on, for audit-compare to check; strict JSON throughout
    assert summary["world_fingerprint"] == world_fingerprint(world) and summary["pairs_fingerprint"] == world_fingerprint(pairs)
    assert summary["pairs_check"]["status"] == "unrecorded"  # the hand-made pairs.json records no world
    json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"bare {c} in AUDIT.json"))
    audit = load_audit(out)
    assert audit.arrays["events/val/l2"].shape == (12,) and audit.arrays["pairs/lead_braking/pair_id"].tolist() == [0, 1, 2, 3]
    assert (tmp_path / "vad.png").read_bytes()[:4] == b"\x89PNG"


def test_the_expert_is_the_reference_point_and_the_comparison_runs(world_run_pairs, tmp_path):
    world, run, pairs = world_run_pairs
    expert = load_audit(_audit(tmp_path, "expert", "expert", world, pairs))
    s = expert.summary
    assert s["pairs"]["lead_braking"]["response_error"]["value"] == 0.0
    assert s["pairs"]["lead_braking"]["response_ratio"]["value"] == pytest.approx(1.0)
    assert s["pairs"]["crosswalk_paint"]["spurious_sensitivity"]["value"] == 0.0
    assert s["events"]["val"]["keyframe_l2"]["value"] in (0.0, None)
    assert "skipped" in s["reliance"]
    cv = _audit(tmp_path, "cv", "constant-velocity", world, pairs, "--limit", "2")
    vad = _audit(tmp_path, "vad", run / "last.pt", world, pairs)
    result = compare_audits({"VAD": [vad, vad], "constant-velocity": [cv], "expert": [expert]}, reference="expert", n_boot=200)
    assert result["seeds"] == {"VAD": 2, "constant-velocity": 1, "expert": 1}
    err = result["metrics"]["pairs/lead_braking/response_error"]
    assert err["expert"]["diff"] == {"value": 0.0, "ci": [0.0, 0.0], "replicates": 200}
    assert err["VAD"]["std"] == 0.0 and err["VAD"]["diff"]["value"] == pytest.approx(err["VAD"]["mean"])
    assert err["constant-velocity"]["frames"] == 2  # --limit 2: the pairs every audit shares
    assert "expert" not in result["metrics"]["reliance/agents_swap"]  # the expert has no reliance
    assert result["metrics"]["reliance/agents_swap"]["VAD"]["diff"] is None
    assert "pairs/lead_braking/response_error" in format_comparison(result)
    assert audit_figure(result, tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    np.testing.assert_array_equal(load_audit(cv).arrays["events/val/token"], expert.arrays["events/val/token"][:2])


def test_audit_explains_itself(capsys):
    with pytest.raises(SystemExit) as done:
        main(["audit", "--help"])
    assert done.value.code == 0 and "last.pt" in capsys.readouterr().out


def test_bad_paths_are_named(world_run_pairs, tmp_path, capsys):
    world, run, pairs = world_run_pairs
    base = ["audit", "--data", str(world), "--out", str(tmp_path / "a.json"), "--quiet"]
    assert main([*base, "--checkpoint", str(tmp_path / "no-run")]) == 1
    assert "no-run: no such run folder or file" in capsys.readouterr().err
    (tmp_path / "empty-run").mkdir()
    assert main([*base, "--checkpoint", str(tmp_path / "empty-run")]) == 1
    assert "holds no last.pt" in capsys.readouterr().err
    legacy = torch.load(run / "last.pt", weights_only=True)  # a best.pt as older versions wrote it: chosen on val
    del legacy["selected_on"], legacy["selection"]
    torch.save({**legacy, "best_val": 0.5}, tmp_path / "best.pt")
    assert main([*base, "--checkpoint", str(tmp_path / "best.pt")]) == 1
    assert "best.pt was selected on val" in capsys.readouterr().err
    assert main([*base, "--checkpoint", "expert", "--pairs", str(tmp_path / "no-pairs")]) == 1
    assert "--pairs" in (err := capsys.readouterr().err) and "no-pairs: no such folder" in err
    assert main([*base, "--checkpoint", "expert", "--splits", "val", "cf_nowhere"]) == 1
    assert "no split 'cf_nowhere'" in capsys.readouterr().err
    assert not (tmp_path / "a.json").exists()


def test_audit_compare_prints_the_differences_testbed_and_verdicts(world_run_pairs, tmp_path, capsys):
    world, run, pairs = world_run_pairs
    expert = _audit(tmp_path, "expert", "expert", world, pairs)
    vad = _audit(tmp_path, "vad", run / "last.pt", world, pairs)
    capsys.readouterr()
    out = tmp_path / "cmp.json"
    assert main(["audit-compare", "--reference", "VAD", "--control", "Oracle", "--planner", f"VAD={vad},{vad}",
                 "--planner", f"Oracle={expert}", "--bootstrap", "200", "--out", str(out), "--figure", str(tmp_path / "cmp.png")]) == 0
    printed = capsys.readouterr().out
    assert "pairs/crosswalk_paint/spurious_sensitivity" in printed and "not judged" in printed
    result = json.loads(out.read_text())
    assert result["comparison"]["seeds"] == {"VAD": 2, "Oracle": 1} and result["testbed"]["control"] == "Oracle"
    assert "verdicts" not in result  # no CausalVAD among the planners
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["audit-compare", "--reference", "X", "--planner", f"VAD={vad}"]) == 1
    assert "--reference 'X' is not among the planners" in capsys.readouterr().err
    assert main(["audit-compare", "--reference", "VAD", "--planner", f"VAD={tmp_path / 'missing.json'}"]) == 1
    assert "missing.json does not exist" in capsys.readouterr().err


def test_the_audit_panels_clip_a_squashing_bar_and_wrap_their_titles():
    from causalvad.audit.figure import _panel
    from causalvad.viz.style import new_figure

    fig = new_figure(4, 3)
    ax = fig.subplots()
    cells = {"jaywalker": {"VAD": {"mean": 30.0, "ci": [29.0, 31.0]}}, "cut_in": {"VAD": {"mean": 1.0, "ci": [0.5, 1.5]}},
             "lead_braking": {"VAD": {"mean": 0.5, "ci": [None, None]}}}
    _panel(ax, "causal response error (m) " * 3, cells, ["VAD"])
    assert ax.get_ylim()[1] == pytest.approx(5.0 * 1.25) and any(t.get_text() == "▲ 30.000" for t in ax.texts)
    assert "\n" in ax.get_title()  # a long title is wrapped, not cut
