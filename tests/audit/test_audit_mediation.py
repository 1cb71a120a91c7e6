"""Which planning site carries a response (audit/mediation.py): hand-computed on a toy planner whose
plan is a known sum of its sites, and `causalvad agent-use --pairs` end to end on a smoke run."""

import json

import numpy as np
import pytest
from audit_pairs import smoke_world_and_run, write_pair_store
from test_audit_reliance import TwoReads, frame_value

from causalvad.audit.mediation import MEDIATION_KEYS, site_mediation, summarize_mediation
from causalvad.data.batch import collate
from causalvad.data.store import open_store
from causalvad.engine.inference import load_trained


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    root = tmp_path_factory.mktemp("mediation")
    world, run = smoke_world_and_run(root)
    val = open_store(world, "val")
    # pair i: val frame i, then val frame i + 1 as its "intervened" arm (a different raster, so a different c)
    pairs = [(val[i], val[i + 1]) for i in range(5)]
    write_pair_store(root / "pairs", {"swap_frames": ("causal", pairs), "same_frame": ("spurious", [(val[0], val[0])] * 2)})
    return world, run, root / "pairs"


def test_the_toy_response_splits_as_its_sum_of_sites(smoke):
    """TwoReads plans u = mean A1 + 10 mean A2 + 100 mean M = c + 20 c + 300 c, at every step. Holding
    the agents at the factual arm keeps 300 Δc of the 321 Δc response; holding the map keeps 21 Δc."""
    _, run, pairs = smoke
    model, _, _ = load_trained(run / "last.pt")
    toy = TwoReads(model).eval()
    store = open_store(pairs, "swap_frames")
    c = np.array([frame_value(collate([store[i]]).inputs).item() for i in range(len(store))], np.float64)
    dc = np.abs(c[1::2] - c[0::2])  # arms stored factual, intervened
    assert np.all(dc > 0)
    out = site_mediation(toy, store)
    assert np.array_equal(out["pair_id"], np.arange(5))
    assert np.allclose(out["response"], 321 * dc, rtol=1e-4)
    assert np.allclose(out["held_agents"], 300 * dc, rtol=1e-4)
    assert np.allclose(out["held_map"], 21 * dc, rtol=1e-4)
    s = summarize_mediation(out, replicates=200)
    assert s["pairs"] == 5 and set(MEDIATION_KEYS) <= set(s)
    assert s["carried_by_agents"]["value"] == pytest.approx(21 / 321, rel=1e-3)
    assert s["carried_by_map"]["value"] == pytest.approx(300 / 321, rel=1e-3)
    # a ratio of sums, not a mean of per-pair ratios: every pair has the same ratio here, so the interval is a point
    assert s["carried_by_map"]["ci"] == pytest.approx([300 / 321] * 2, rel=1e-3)
    assert all(site.__class__.__name__ == "IdentityQuerySite" for site in (toy.sites.agents_before_planning, toy.sites.map_before_planning))


def test_identical_arms_respond_zero_and_carry_no_share(smoke):
    _, run, pairs = smoke
    model, _, _ = load_trained(run / "last.pt")
    out = site_mediation(model, open_store(pairs, "same_frame"))
    for key in ("expert_response", "response", "held_agents", "held_map"):
        assert np.array_equal(out[key], np.zeros(2)), key
    s = summarize_mediation(out)
    assert s["response"]["value"] == 0.0 and np.isnan(s["carried_by_agents"]["value"])


def test_agent_use_with_pairs_writes_the_mediation(smoke, tmp_path, capsys):
    from causalvad.cli import main

    world, run, pairs = smoke
    out = tmp_path / "use.json"
    assert main(["agent-use", "--checkpoint", str(run), "--data", str(world), "--splits", "val", "--pairs", str(pairs),
                 "--interventions", "swap_frames", "--out", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    assert list(result["mediation"]) == ["swap_frames"] and result["intervention_kinds"] == {"swap_frames": "causal"}
    assert result["mediation"]["swap_frames"]["pairs"] == 5
    assert "which planning site carries the response" in capsys.readouterr().out
    # bad input fails before any model work, naming what was expected
    assert main(["agent-use", "--checkpoint", str(run), "--data", str(world), "--pairs", str(pairs), "--interventions", "nope"]) == 1
    assert "--interventions nope: not in" in capsys.readouterr().err
    assert main(["agent-use", "--checkpoint", str(run), "--data", str(world), "--interventions", "swap_frames"]) == 1
    assert "--interventions needs --pairs" in capsys.readouterr().err


def test_the_printed_responses_say_they_are_means_over_the_steps():
    from causalvad.audit.format import format_mediation

    cell = {"value": 0.5, "ci": [0.4, 0.6]}
    text = format_mediation("VAD", {"jaywalker": {"pairs": 3, **{k: cell for k in MEDIATION_KEYS}}}, {"jaywalker": "causal"})
    head = text.splitlines()[1]
    assert "mean expert response (m)" in head and "mean plan response (m)" in head
    assert "averaged over the 6 steps" in text.splitlines()[0]
