"""Pair metrics (response error / ratio, spurious sensitivity) and reading a pair store."""

import json

import numpy as np
import pytest
from audit_pairs import braking, tag, with_crosswalk, write_pair_store
from sample_factory import make_sample

from causalvad.world.pairs_store import list_interventions, pair_index, prefix_for_pairs
from causalvad.audit.responses import causal_metrics, pair_arrays, response_ratio, spurious_metrics
from causalvad.data.store import StoreWriter, open_store


def _pairs(root):
    base = [make_sample(i, scene=f"s{i}", speed=4.0 + i) for i in range(3)]
    flagged = [with_crosswalk(s).replace(context={**s.context, "crosswalk_paint": True}) for s in base]
    write_pair_store(root, {
        "lead_braking": ("causal", [(s, braking(s)) for s in base]),
        "crosswalk_paint": ("spurious", [(s, f) for s, f in zip(base, flagged)]),
    })
    return root


def _arms(root, name, plan_of):
    store = open_store(root, name)
    samples = list(store)
    _, f, i = pair_index(samples, root / name)
    plans = np.stack([plan_of(s) for s in samples])
    expert = np.stack([s.ego_future for s in samples])
    return pair_arrays(plans[f], plans[i], expert[f], expert[i])


def test_a_planner_that_copies_the_expert_has_error_0_ratio_1_sensitivity_0(tmp_path):
    root = _pairs(tmp_path)
    assert [(x.name, x.kind) for x in list_interventions(root)] == [("lead_braking", "causal"), ("crosswalk_paint", "spurious")]
    causal = causal_metrics(_arms(root, "lead_braking", lambda s: s.ego_future))
    assert causal == {"response_error": 0.0, "response_ratio": pytest.approx(1.0), "num_pairs": 3, "num_ratio_pairs": 3}
    assert spurious_metrics(_arms(root, "crosswalk_paint", lambda s: s.ego_future))["spurious_sensitivity"] == 0.0


def test_an_offset_when_the_paint_is_there_is_exactly_the_sensitivity(tmp_path):
    root = _pairs(tmp_path)

    def planner(s):  # the expert, moved 0.3 m to the right at every step when crosswalk paint is present
        return s.ego_future + (np.array([0.3, 0.0]) if s.context.get("crosswalk_paint") else 0.0)

    m = spurious_metrics(_arms(root, "crosswalk_paint", planner))
    assert m["spurious_sensitivity"] == pytest.approx(0.3, abs=1e-12) and m["num_pairs"] == 3


def test_response_error_and_ratio_on_two_pairs_by_hand():
    factual = np.zeros((2, 6, 2))
    expert_int = np.zeros((2, 6, 2))
    expert_int[0, :, 1], expert_int[1, :, 1] = -1.0, -2.0   # the expert stops 1 m / 2 m shorter at every step
    plan_int = np.zeros((2, 6, 2))
    plan_int[0, :, 1] = -0.5                                 # pair 0: half the expert's response
    plan_int[1] = [1.5, -2.0]                                # pair 1: the right braking, plus 1.5 m sideways
    a = pair_arrays(factual, plan_int, factual, expert_int)
    # pair 0: |dplan - dexpert| = 0.5, ratio 0.5 / 1; pair 1: |(1.5, 0)| = 1.5, ratio |(1.5, -2)| / 2 = 2.5 / 2
    np.testing.assert_allclose(a["response_error"], [0.5, 1.5])
    np.testing.assert_allclose(response_ratio(a), [0.5, 1.25])
    m = causal_metrics(a)
    assert m["response_error"] == pytest.approx(1.0) and m["response_ratio"] == pytest.approx(0.875)


def test_pairs_whose_expert_barely_responds_have_no_ratio():
    z = np.zeros((2, 6, 2))
    expert_int = z.copy()
    expert_int[0, :, 1] = -1.0
    expert_int[1, :, 1] = -0.05  # 5 cm: below the 0.1 m floor
    a = pair_arrays(z, z, z, expert_int)
    m = causal_metrics(a)
    assert m["num_ratio_pairs"] == 1 and m["response_ratio"] == 0.0
    assert np.isnan(response_ratio(a)[1])


def test_pair_store_without_index_and_with_a_broken_one(tmp_path):
    s = make_sample(0)
    write_pair_store(tmp_path / "a", {"jaywalker": ("causal", [(s, braking(s))])}, index=False)
    assert [(x.name, x.kind) for x in list_interventions(tmp_path / "a")] == [("jaywalker", "causal")]
    bad = tmp_path / "a" / "pairs.json"
    bad.write_text(json.dumps({"interventions": {"jaywalker": {"kind": "maybe"}}}))
    with pytest.raises(ValueError, match=r"pairs.json: field 'interventions.jaywalker.kind' is 'maybe'"):
        list_interventions(tmp_path / "a")
    with pytest.raises(FileNotFoundError, match="no such folder"):
        list_interventions(tmp_path / "nowhere")


def test_a_pair_missing_its_arm_is_named(tmp_path):
    s = make_sample(0)
    writer = StoreWriter(tmp_path, "cut_in", {"test": 1}, num_shards=1)
    writer.write_shard(0, [tag(s, 7, "factual", "cut_in", "causal")])
    writer.finish()
    with pytest.raises(ValueError, match="pair_id 7 has only"):
        pair_index(list(open_store(tmp_path, "cut_in")), tmp_path / "cut_in")


def test_prefix_for_pairs_covers_whole_pairs_whatever_the_order():
    s = [make_sample(i) for i in range(3)]
    interleaved = [tag(x, p, arm, "n", "causal") for p, x in enumerate(s) for arm in ("factual", "intervened")]
    blocks = [tag(x, p, "factual", "n", "causal") for p, x in enumerate(s)] + [tag(x, p, "intervened", "n", "causal") for p, x in enumerate(s)]
    assert prefix_for_pairs(interleaved, 2, "here") == 4
    assert prefix_for_pairs(blocks, 2, "here") == 5   # factual 0, 1, 2, then intervened 0, 1
    assert prefix_for_pairs(blocks, 0, "here") == 0
