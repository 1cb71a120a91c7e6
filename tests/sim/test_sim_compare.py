"""`causalvad drive-compare` (sim/compare.py) on hand-built DRIVE.json files."""

import json

import numpy as np
import pytest

from causalvad.sim.compare import compare_drives, format_drive_comparison, load_drive


def _route(name, ds, rc, success, collisions=0, pdms=None, frames=2):
    infractions = [{"kind": "collision_vehicle", "time_s": 1.0}] * collisions + [{"kind": "off_road", "time_s": 2.0}]
    record = {"name": name, "ds": ds, "rc": rc, "success": success, "infractions": infractions}
    if pdms is not None:
        record["pdms"] = {"pdms": pdms, "nc": 1.0, "dac": 1.0, "ttc": 1.0, "ep": pdms, "comfort": 1.0, "num_frames": frames}
    return record


def _drive(tmp_path, file, routes, wrap=False, **settings):
    drive = {"split": "val", "world_seed": 0, "reactive": False, "perturb": None, "replan_hz": 2.0, "pdms_every_s": 2.0,
             "routes": routes, **settings}
    path = tmp_path / file
    path.write_text(json.dumps({"closed_loop": drive} if wrap else drive))
    return path


def _pair(tmp_path):
    ref = _drive(tmp_path, "ref.json", [_route("r0", 100.0, 1.0, True, pdms=0.9, frames=2),
                                        _route("r1", 50.0, 0.5, False, collisions=1, pdms=0.5, frames=2),
                                        _route("r2", 20.0, 0.2, False, collisions=2, pdms=0.3, frames=4)])
    new = _drive(tmp_path, "new.json", [_route("r0", 100.0, 1.0, True, pdms=1.0, frames=2),
                                        _route("r1", 80.0, 0.8, True, pdms=0.7, frames=2),
                                        _route("r2", 20.0, 0.2, False, collisions=1, pdms=0.3, frames=4)], wrap=True)
    return ref, new


def test_values_and_paired_differences_are_the_hand_computed_ones(tmp_path):
    ref, new = _pair(tmp_path)
    result = compare_drives({"VAD": [ref], "New": [new]}, reference="VAD", n_boot=500)
    assert result["routes"] == 3
    vad, other = result["planners"]["VAD"]["metrics"], result["planners"]["New"]["metrics"]
    assert vad["driving_score"]["value"] == pytest.approx(170.0 / 3)
    assert other["driving_score"]["difference"]["value"] == pytest.approx(10.0)  # (0 + 30 + 0) / 3
    assert other["success_rate"]["difference"]["value"] == pytest.approx(1.0 / 3)
    assert vad["collisions_per_route"]["value"] == pytest.approx(1.0)  # off-road is no collision
    assert other["collisions_per_route"]["difference"]["value"] == pytest.approx(-2.0 / 3)
    # PDMS is the mean over key frames: routes weigh 2, 2 and 4 frames
    assert vad["pdms"]["value"] == pytest.approx((2 * 0.9 + 2 * 0.5 + 4 * 0.3) / 8)
    assert other["pdms"]["difference"]["value"] == pytest.approx((2 * 0.1 + 2 * 0.2) / 8)
    lo, hi = other["driving_score"]["difference"]["ci"]
    assert 0.0 <= lo <= 10.0 <= hi <= 30.0  # a resampled mean of the per-route gains 0, 30, 0
    assert "difference" not in vad["driving_score"]
    text = format_drive_comparison(result)
    assert "driving_score" in text and "Δ +10.0" in text


def test_a_planner_against_itself_differs_by_exactly_zero(tmp_path):
    ref, _ = _pair(tmp_path)
    result = compare_drives({"A": [ref], "B": [ref]}, reference="A", n_boot=200)
    for cell in result["planners"]["B"]["metrics"].values():
        assert cell["difference"]["value"] == 0.0 and cell["difference"]["ci"] == [0.0, 0.0]


def test_seeds_are_averaged_and_add_their_spread_to_the_interval(tmp_path):
    ref, new = _pair(tmp_path)
    one = compare_drives({"VAD": [ref], "New": [new]}, reference="VAD", n_boot=2000)
    two = compare_drives({"VAD": [ref, new], "New": [new, new]}, reference="VAD", n_boot=2000)
    cell = two["planners"]["VAD"]["metrics"]["driving_score"]
    assert two["planners"]["VAD"]["seeds"] == 2 and cell["value"] == pytest.approx((170.0 / 3 + 200.0 / 3) / 2)
    assert cell["std"] == pytest.approx(np.std([170.0 / 3, 200.0 / 3], ddof=1))
    assert two["planners"]["New"]["metrics"]["driving_score"]["difference"]["value"] == pytest.approx(5.0)
    width = lambda r: np.diff(r["planners"]["New"]["metrics"]["driving_score"]["difference"]["ci"])[0]  # noqa: E731
    assert width(two) > 0 and width(one) > 0


def test_runs_on_other_routes_or_settings_are_refused_by_name(tmp_path):
    ref, _ = _pair(tmp_path)
    other = _drive(tmp_path, "other.json", [_route("r0", 1, 1, True), _route("r9", 1, 1, True), _route("r2", 1, 1, True)])
    with pytest.raises(ValueError, match=r"other\.json: field 'routes' differs"):
        compare_drives({"A": [ref], "B": [other]}, reference="A")
    reactive = _drive(tmp_path, "reactive.json", json.loads(ref.read_text())["routes"], reactive=True)
    with pytest.raises(ValueError, match=r"reactive\.json: field 'reactive' differs.*True \(expected False\)"):
        compare_drives({"A": [ref], "B": [reactive]}, reference="A")
    perturbed = _drive(tmp_path, "zero.json", json.loads(ref.read_text())["routes"], perturb={"factor": 0.0})
    result = compare_drives({"A": [ref], "A x0": [perturbed]}, reference="A", n_boot=100)  # same routes: paired
    assert result["planners"]["A x0"]["perturb"] == [{"factor": 0.0}]
    with pytest.raises(ValueError, match="--reference 'C' is not among"):
        compare_drives({"A": [ref]}, reference="C")


def test_bad_files_name_the_file_and_the_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_drive(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match=r"bad\.json: not JSON"):
        load_drive(tmp_path / "bad.json")
    (tmp_path / "audit.json").write_text(json.dumps({"suites": {}}))
    with pytest.raises(ValueError, match=r"audit\.json: field 'routes' missing"):
        load_drive(tmp_path / "audit.json")
    (tmp_path / "short.json").write_text(json.dumps({"routes": [{"name": "r0", "ds": 1.0, "rc": 1.0, "success": True}]}))
    with pytest.raises(ValueError, match=r"short\.json: routes\[0\] lacks field 'infractions'"):
        load_drive(tmp_path / "short.json")


def test_the_command_prints_and_writes_the_comparison(tmp_path, capsys):
    from causalvad.cli import main

    ref, new = _pair(tmp_path)
    out = tmp_path / "cmp.json"
    assert main(["drive-compare", "--reference", "VAD", "--planner", f"VAD={ref}", "--planner", f"New={new}",
                 "--bootstrap", "200", "--out", str(out)]) == 0
    assert "3 routes, paired" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    assert saved["planners"]["New"]["metrics"]["driving_score"]["difference"]["value"] == pytest.approx(10.0)
    assert "verdicts" not in saved  # no CausalVAD among the planners
    assert main(["drive-compare", "--reference", "VAD", "--planner", f"VAD={ref}", "--planner", f"New={new}",
                 "--claims-of", "New", "--bootstrap", "200", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "paper claims, New against VAD:" in printed and "not judged (1 seed; 3 needed)" in printed
    assert [v["verdict"] for v in json.loads(out.read_text())["verdicts"]] == ["not judged (1 seed; 3 needed)"] * 3
    assert main(["drive-compare", "--reference", "VAD", "--planner", f"VAD={tmp_path / 'nope.json'}"]) != 0
    assert "DRIVE file" in capsys.readouterr().err and not (tmp_path / "nope.json").exists()


def test_closed_loop_claims_are_judged_with_three_seeds(tmp_path):
    """as_comparison feeds eval.verdicts: a planner better on DS in every route and seed reproduces
    the DS claim; one whose PDMS equals VAD's, an interval that excludes the paper's +8.3 %, does not."""
    from causalvad.eval.verdicts import CLOSED_LOOP_CLAIMS, claim_verdicts
    from causalvad.sim.compare import as_comparison

    def runs(name, ds, pdms, success):
        return [_drive(tmp_path, f"{name}{s}.json", [_route(f"r{i}", ds + s + i, 0.5, success[i % 2], pdms=pdms + 0.001 * i)
                                                      for i in range(12)]) for s in range(3)]

    vad = runs("vad", 40.0, 0.80, (False, False))
    new = runs("new", 60.0, 0.80, (False, False))
    result = compare_drives({"VAD": vad, "CausalVAD": new}, reference="VAD", n_boot=500)
    comparison = as_comparison(result)
    assert comparison["seeds"] == {"VAD": 3, "CausalVAD": 3}
    assert comparison["metrics"]["closed_loop/driving_score"]["VAD"]["diff"] is None
    verdicts = {v["claim"].split(" (")[0]: v["verdict"] for v in claim_verdicts(comparison, claims=CLOSED_LOOP_CLAIMS)}
    assert verdicts["higher driving score"] == "reproduced"
    assert verdicts["higher closed-loop PDMS"] == "not reproduced"  # [0, 0] excludes +8.3 % of 0.8
    assert verdicts["higher success rate"] == "inconclusive"  # 0 against 0: +37 % of 0 is 0, inside [0, 0]


def test_perturbed_drives_are_judged_on_the_zero_shot_claim_or_on_none(tmp_path, capsys):
    """Runs that read the ego velocity as 0 face the paper's zero-shot claim, not its clean closed-loop
    ones; runs perturbed otherwise, or differently from each other, face no claim at all."""
    from causalvad.cli import main
    from causalvad.eval.verdicts import CLOSED_LOOP_CLAIMS, ZERO_SHOT_CLAIMS, closed_loop_claims

    routes = [_route(f"r{i}", 40.0 + i, 0.5, False, pdms=0.5) for i in range(3)]
    zero = {"factor": 0.0}
    files = {name: _drive(tmp_path, f"{name}.json", routes, perturb=perturb)
             for name, perturb in {"clean": None, "x0": zero, "x0b": zero, "half": {"factor": 0.5}}.items()}

    def claims(ref, new):
        result = compare_drives({"VAD": [files[ref]], "New": [files[new]]}, reference="VAD", n_boot=50)
        return closed_loop_claims([p for planner in result["planners"].values() for p in planner["perturb"]])

    assert claims("clean", "clean") is CLOSED_LOOP_CLAIMS
    assert claims("x0", "x0b") is ZERO_SHOT_CLAIMS
    assert claims("half", "half") is None and claims("clean", "x0") is None
    out = tmp_path / "cmp.json"
    assert main(["drive-compare", "--reference", "VAD", "--planner", f"VAD={files['x0']}", "--planner",
                 f"New={files['x0b']}", "--claims-of", "New", "--bootstrap", "50", "--out", str(out)]) == 0
    assert "higher PDMS with the ego velocity read as 0" in capsys.readouterr().out
    assert [v["claim"] for v in json.loads(out.read_text())["verdicts"]] == [c[0] for c in ZERO_SHOT_CLAIMS]
    assert main(["drive-compare", "--reference", "VAD", "--planner", f"VAD={files['half']}", "--planner",
                 f"New={files['half']}", "--claims-of", "New", "--bootstrap", "50", "--out", str(out)]) == 0
    assert "no paper claim for New against VAD" in capsys.readouterr().out
    assert "verdicts" not in json.loads(out.read_text())


def test_rc_and_sr_print_in_percent_and_few_routes_are_never_starred(tmp_path):
    ref, new = _pair(tmp_path)
    text = format_drive_comparison(compare_drives({"VAD": [ref], "New": [new]}, reference="VAD", n_boot=300))
    assert "route_completion (%): VAD 56.7" in text  # (1.0 + 0.5 + 0.2) / 3 as a percentage
    assert "success_rate (%): VAD 33.3" in text
    assert "driving_score: VAD 56.7" in text  # DS stays on 0..100
    assert "no difference starred: 3 route(s), a star needs at least 10" in text and " *" not in text


def test_a_clear_gain_over_enough_routes_is_starred(tmp_path):
    ref = _drive(tmp_path, "ref.json", [_route(f"r{i}", 40.0 + i, 0.5, False) for i in range(12)])
    new = _drive(tmp_path, "new.json", [_route(f"r{i}", 80.0 + 2 * i, 1.0, True) for i in range(12)])
    text = format_drive_comparison(compare_drives({"VAD": [ref], "New": [new]}, reference="VAD", n_boot=300))
    assert "* where the interval excludes 0" in text
    ds = next(line for line in text.splitlines() if line.strip().startswith("driving_score"))
    assert ds.endswith("] *)")  # gains 40..51 over 12 routes
    rc = next(line for line in text.splitlines() if line.strip().startswith("route_completion"))
    assert rc.endswith("(Δ +50.0 [+50.0, +50.0])")  # every route gains 50 %: a degenerate interval, no star
