"""The head of report.md (reproduce/report_summary.py, report.py) on hand-built tables: a smoke
run says so first, verdicts below 3 seeds read 'not judged' and are never bold."""

from causalvad.eval.verdicts import bite_verdict, not_judged, shown
from causalvad.reproduce.audit_report import audit_lines
from causalvad.reproduce.closed_loop_tables import paired_lines
from causalvad.reproduce.report import write_report
from causalvad.reproduce.report_summary import summary_lines

HORIZONS = ("1s", "2s", "3s", "avg")


def _planning(l2):
    return {"L2": {h: l2 for h in HORIZONS}, "collision": {h: 0.5 for h in HORIZONS}}


def _testbed(seeds, bites=False):
    return {"control": "Oracle", "reference": "VAD", "bites": bites, "judged": seeds >= 3, "seeds": seeds,
            "better": {"suites": 1, "causal": 0, "spurious": 2}, "of": {"suites": 5, "causal": 5, "spurious": 7},
            "needed": {"suites_or_causal": 4, "spurious": 3}}


def _claims(verdict, seeds):
    return [{"claim": "lower open-loop L2 on val", "planner": "CausalVAD", "reference": "VAD", "verdict": verdict,
             "better": 0, "worse": 0, "seeds": seeds, "items": []}]


def _meta(preset="smoke", seeds=1):
    return {"preset": preset, "seeds": seeds, "protocol": "stp3", "collision": "grid", "machine": "x86_64, 1 threads",
            "torch": "2", "wall_seconds": 60.0,
            "checkpoints": {"VAD": [{"seed": 0, "file": "last.pt", "step": 4}], "CausalVAD": [{"seed": 0, "step": 4}]}}


def test_the_wording_below_three_seeds():
    assert not_judged(1) == "not judged (1 seed; 3 needed)" and not_judged(2) == "not judged (2 seeds; 3 needed)"
    assert shown(not_judged(1)) == "not judged (1 seed; 3 needed)" and shown("reproduced") == "**reproduced**"
    assert shown("not measured") == "not measured"
    assert bite_verdict(_testbed(1)) == "not judged (1 seed; 3 needed)"
    assert bite_verdict(_testbed(3, bites=True)) == "the testbed bites"


def test_a_smoke_summary_warns_first_and_judges_nothing():
    tables = {"main": {"VAD": _planning(0.8), "CausalVAD": _planning(0.7)}, "testbed": _testbed(1),
              "verdicts": _claims(not_judged(1), 1)}
    lines = summary_lines(tables, _meta())
    text = "\n".join(lines)
    assert lines[0] == "## Summary" and lines[2].startswith("> **Smoke run** (preset `smoke`: each model trained 4 steps")
    assert "say nothing about the methods" in text
    assert "Does the testbed bite (Oracle against VAD)? not judged (1 seed; 3 needed)." in text
    assert "lower open-loop L2 on val: not judged (1 seed; 3 needed)" in text
    assert "the testbed does not bite" not in text and "**not judged" not in text
    assert "VAD 0.800 m; CausalVAD 0.700 m" in text
    assert "Smoke run" not in "\n".join(summary_lines(tables, _meta(preset="nano")))


def test_judged_verdicts_are_bold_in_the_summary_and_the_tables():
    tables = {"testbed": _testbed(3, bites=True), "verdicts": _claims("reproduced", 3)}
    text = "\n".join(summary_lines(tables, _meta(preset="nano", seeds=3)))
    assert "? **the testbed bites**." in text and ": **reproduced**" in text
    audit = {"reference": "VAD", "planners": ["VAD"], "seeds": {"VAD": 1}, "metrics": {}}
    one = "\n".join(audit_lines({"audit": audit, "testbed": _testbed(1), "verdicts": _claims(not_judged(1), 1)}))
    assert "Verdict: not judged (1 seed; 3 needed)" in one and "**the testbed" not in one
    assert "| not judged (1 seed; 3 needed) |" in one
    paired = {"reference": "VAD", "routes": 2, "planners": {"VAD": {"seeds": 1, "metrics": {}}}}
    assert paired_lines(paired, _claims(not_judged(1), 1))[-1] == "- lower open-loop L2 on val: not judged (1 seed; 3 needed)"


def test_the_report_opens_with_its_summary(tmp_path):
    cells = {"VAD": _planning(0.8), "CausalVAD": _planning(0.7)}
    nested = {m: {"x": c} for m, c in cells.items()}
    upstream = {m: {k: 0.1 for k in ("NDS", "mAP", "map_mAP", "minADE", "minFDE", "MR")} for m in cells}
    tables = {"main": cells, "scene_generalization": nested, "ego_status": nested, "context_noise": nested,
              "counterfactual": nested, "upstream": upstream,
              "cost": {m: {"parameters_M": 1.0, "latency_ms": 2.0, "FPS": 3.0} for m in cells}, "testbed": _testbed(1)}
    stds = {k: {} for k in tables}
    text = write_report(tmp_path, tables, stds, _meta(), {}).read_text()
    assert text.index("## Summary") < text.index("Smoke run") < text.index("## Settings") < text.index("## Table 1")


def _family(seeds, bites=False):
    groups = {"causes": ("IV", 4, 5, 4), "agent_suites": ("IV", 1, 3, 2), "spurious": ("Oracle", 3, 7, 3),
              "map_suites": ("Oracle", 0, 2, None)}
    share = {"metric": "pairs/jaywalker/response_error", "share": 0.25, "ci": [0.1, 0.4], "gap_established": True}
    bite = {"reference": "VAD", "bites": bites, "judged": seeds >= 3, "seeds": seeds,
            "groups": {g: {"control": c, "better": b, "of": n, "needed": need, "items": []} for g, (c, b, n, need) in groups.items()}}
    return {"VAD": {"planners": {"plain": "VAD", "oracle": "Oracle", "interventional": "IV", "scis": "CausalVAD"},
                    "candidates": ["CausalVAD"], "bite": bite, "gap_shares": {"causes": {"CausalVAD": [share]}}}}


def test_each_family_is_summed_up_and_its_gap_shares_listed():
    one = "\n".join(summary_lines({"family": _family(1)}, _meta(preset="nano")))
    assert ("- The VAD family against its two controls (causes 4/5, agent-borne suites 1/3, spurious 3/7): "
            "not judged (1 seed; 3 needed).") in one
    three = "\n".join(summary_lines({"family": _family(3)}, _meta(preset="nano", seeds=3)))
    assert "spurious 3/7): **does not bite**." in three  # 1 of 3 agent-borne suites misses its bar of 2
    text = "\n".join(audit_lines({"audit": {"reference": "VAD", "planners": ["VAD"], "seeds": {"VAD": 1}, "metrics": {}},
                                  "family": _family(3)}))
    assert "| agent suites | IV | 1 of 3 | 2 |" in text and "| map suites | Oracle | 0 of 2 | – |" in text
    assert "Verdict for VAD: **the testbed does not bite**." in text
    assert "| causes | pairs/jaywalker/response_error | CausalVAD | +0.25 | [+0.10, +0.40] | established |" in text
