"""Verdicts on hand-made comparisons: the testbed check and the paper-claim rules."""

from causalvad.eval import verdicts
from causalvad.eval.verdicts import CAUSAL, SPURIOUS, SUITES, claim_verdicts, item

bites_check = verdicts.testbed_bites  # imported as testbed_bites, pytest would collect it as a test


def _cell(mean, diff=None, ci=None):
    return {"mean": mean, "std": None, "frames": 10, "diff": None if diff is None else {"value": diff, "ci": ci}}


def _comparison(rows: dict, seeds: int = 3) -> dict:
    """rows: metric id -> {planner: (mean, diff, ci)}; VAD is the reference (mean 1.0)."""
    metrics = {mid: {"VAD": _cell(1.0, 0.0, [0.0, 0.0]), **{p: _cell(*v) for p, v in cells.items()}} for mid, cells in rows.items()}
    return {"reference": "VAD", "planners": ["VAD", "Oracle", "CausalVAD"], "metrics": metrics,
            "seeds": {"VAD": seeds, "Oracle": seeds, "CausalVAD": seeds}}


def test_item_outcomes_follow_the_interval_and_the_direction():
    comp = _comparison({"m": {"A": (1.2, 0.2, [0.1, 0.3]), "B": (0.8, -0.2, [-0.3, -0.1]), "C": (1.0, 0.0, [-0.1, 0.1])}})
    assert item(comp, "m", "A", +1)["outcome"] == "better"
    assert item(comp, "m", "A", -1)["outcome"] == "worse"
    assert item(comp, "m", "B", -1)["outcome"] == "better"
    assert item(comp, "m", "C", +1)["outcome"] == "no difference detected"
    assert item(comp, "m", "missing", +1) is None and item(comp, "other", "A", +1) is None


def test_testbed_bites_needs_four_suites_or_causes_and_three_spurious():
    better_score = (0.9, 0.1, [0.05, 0.15])
    lower = (0.5, -0.5, [-0.6, -0.4])
    rows = {f"events/{s}/balanced_event_score": {"Oracle": better_score} for s in SUITES[:4]}
    rows[f"events/{SUITES[4]}/balanced_event_score"] = {"Oracle": (1.0, 0.0, [-0.1, 0.1])}
    rows.update({f"pairs/{s}/spurious_sensitivity": {"Oracle": lower} for s in SPURIOUS[:3]})
    verdict = bites_check(_comparison(rows))
    assert verdict["bites"] and verdict["better"] == {"suites": 4, "causal": 0, "spurious": 3}
    rows.pop(f"pairs/{SPURIOUS[2]}/spurious_sensitivity")
    assert not bites_check(_comparison(rows))["bites"]  # only 2 spurious
    causal_rows = {f"pairs/{c}/response_error": {"Oracle": lower} for c in CAUSAL[:4]}
    causal_rows.update({f"pairs/{s}/spurious_sensitivity": {"Oracle": lower} for s in SPURIOUS})
    assert bites_check(_comparison(causal_rows))["bites"]  # 4 causes stand in for the suites


def test_claims_reproduced_not_reproduced_inconclusive():
    # L2: the paper claims -27 %: an interval [-0.05, 0.05] around VAD's 1.0 m excludes -0.27 -> not reproduced
    comp = _comparison({"events/val/l2": {"CausalVAD": (1.0, 0.0, [-0.05, 0.05])}})
    l2 = claim_verdicts(comp)[0]
    assert l2["verdict"] == "not reproduced"
    # a wide interval holding both 0 and -0.27 decides nothing
    comp = _comparison({"events/val/l2": {"CausalVAD": (0.9, -0.1, [-0.4, 0.2])}})
    assert claim_verdicts(comp)[0]["verdict"] == "inconclusive"
    comp = _comparison({"events/val/l2": {"CausalVAD": (0.7, -0.3, [-0.4, -0.2])}})
    assert claim_verdicts(comp)[0]["verdict"] == "reproduced"
    # a multi-item claim: 2 of 5 causes better, none worse -> below half -> inconclusive; 3 -> reproduced; worse wins
    lower, higher = (0.5, -0.5, [-0.6, -0.4]), (1.5, 0.5, [0.4, 0.6])
    for n_better, n_worse, expected in ((2, 0, "inconclusive"), (3, 0, "reproduced"), (1, 2, "not reproduced"), (3, 1, "inconclusive")):
        rows = {f"pairs/{c}/response_error": {"CausalVAD": (1.0, 0.0, [-0.1, 0.1])} for c in CAUSAL}
        rows.update({f"pairs/{c}/response_error": {"CausalVAD": lower} for c in CAUSAL[:n_better]})
        rows.update({f"pairs/{c}/response_error": {"CausalVAD": higher} for c in CAUSAL[n_better:n_better + n_worse]})
        causes = [v for v in claim_verdicts(_comparison(rows)) if v["claim"].startswith("responds to causes")][0]
        assert causes["verdict"] == expected, (n_better, n_worse)
    assert claim_verdicts(_comparison({}))[0]["verdict"] == "not measured"


def test_a_suite_without_braking_frames_is_judged_by_its_false_brake_rate():
    comp = _comparison({"events/cf_empty_intersection/balanced_event_score": {"Oracle": (None, None, [None, None])},
                        "events/cf_empty_intersection/false_brake_rate": {"Oracle": (0.1, -0.2, [-0.3, -0.1])}})
    comp["metrics"]["events/cf_empty_intersection/balanced_event_score"]["VAD"] = _cell(None, None, None)
    found = verdicts.suite_item(comp, "cf_empty_intersection", "Oracle")
    assert found["metric"].endswith("false_brake_rate") and found["outcome"] == "better"
    assert bites_check(comp)["better"]["suites"] == 1


def test_fewer_than_three_seeds_decide_nothing():
    comp = _comparison({"events/val/l2": {"CausalVAD": (0.7, -0.3, [-0.4, -0.2])}}, seeds=1)
    assert claim_verdicts(comp)[0]["verdict"] == "not judged (1 seed; 3 needed)"
    lower = (0.5, -0.5, [-0.6, -0.4])
    rows = {f"pairs/{c}/response_error": {"Oracle": lower} for c in CAUSAL}
    rows.update({f"pairs/{s}/spurious_sensitivity": {"Oracle": lower} for s in SPURIOUS})
    assert bites_check(_comparison(rows, seeds=3))["judged"] and not bites_check(_comparison(rows, seeds=2))["judged"]
