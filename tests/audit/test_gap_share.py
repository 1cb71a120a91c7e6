"""The share of the plain -> control gap a candidate closes, on hand-made audits."""

import json

import numpy as np
import pytest

from causalvad.audit.gap_share import gap_share
from causalvad.audit.run import Audit


def _audit(errors) -> Audit:
    """One seed's audit holding the jaywalker response error of each of its pairs (m)."""
    errors = np.asarray(errors, dtype=np.float64)
    arrays = {"pairs/jaywalker/kind": np.array("causal"), "pairs/jaywalker/pair_id": np.arange(len(errors)),
              "pairs/jaywalker/response_error": errors, "pairs/jaywalker/response_ratio": np.full(len(errors), 0.5),
              "pairs/jaywalker/plan_response": errors, "pairs/jaywalker/expert_response": 2 * errors}
    return Audit(summary={}, arrays=arrays)


def test_share_is_the_gap_closed_with_a_bootstrap_interval():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.0, 1.0, 200)  # pair difficulty, shared by every planner
    audits = {"plain": [_audit(base + 4.0), _audit(base + 4.2)],
              "scis": [_audit(base + 3.0), _audit(base + 3.2)],      # a quarter of the way
              "control": [_audit(base + 0.0), _audit(base + 0.2)]}
    share = gap_share(audits, "pairs/jaywalker/response_error", "plain", "scis", "control", n_boot=300)
    assert share["share"] == pytest.approx(0.25) and share["gap"] == pytest.approx(4.0)
    lo, hi = share["ci"]
    assert lo <= 0.25 <= hi and hi - lo < 0.2  # the shared pair draw cancels the pairs' difficulty
    assert share["gap_established"] and share["frames"] == 200


def test_without_a_gap_the_share_is_flagged_and_a_missing_metric_is_none():
    rng = np.random.default_rng(1)
    same = [_audit(rng.uniform(0, 1, 50)) for _ in range(3)]
    audits = {"plain": same, "scis": same, "control": [_audit(rng.uniform(0, 1, 50)) for _ in range(3)]}
    share = gap_share(audits, "pairs/jaywalker/response_error", "plain", "scis", "control", n_boot=200)
    assert not share["gap_established"]
    assert gap_share(audits, "pairs/cut_in/response_error", "plain", "scis", "control") is None


def test_audit_compare_judges_the_family_and_prints_the_gap_shares(tmp_path, capsys):
    from causalvad.audit.run import FORMAT, save_audit
    from causalvad.cli import main

    rng = np.random.default_rng(2)
    base = rng.uniform(0.0, 1.0, 60)
    specs = {}
    for name, offset in (("Plain", 4.0), ("SCIS", 2.0), ("IV", 0.0), ("Oracle", 4.0)):
        paths = []
        for seed in range(3):
            path = tmp_path / f"{name}-s{seed}.json"
            audit = _audit(base + offset + 0.1 * seed)
            audit.summary = {"format": FORMAT}
            save_audit(path, audit)
            paths.append(str(path))
        specs[name] = ",".join(paths)
    out = tmp_path / "comparison.json"
    args = ["audit-compare", "--reference", "Plain", "--control", "Oracle", "--interventional", "IV",
            *(a for name, paths in specs.items() for a in ("--planner", f"{name}={paths}")), "--gap-of", "SCIS",
            "--bootstrap", "200", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "causes        IV better on 1/1 (needs 4)" in printed and "the testbed does not bite" in printed
    result = json.loads(out.read_text())
    (jaywalker,) = result["gap_shares"]["causes"]["SCIS"]
    assert jaywalker["share"] == pytest.approx(0.5) and jaywalker["control"] == "IV"
    assert main([a for a in args if a not in ("--interventional", "IV")]) == 1  # --gap-of alone is refused
