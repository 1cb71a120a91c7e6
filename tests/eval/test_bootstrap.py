"""Bootstrap intervals: one planner, and the hierarchical paired difference across seeds."""

import numpy as np
import pytest

from causalvad.eval.bootstrap import Estimand, difference_interval, interval, point, ratio, replicates


def _planners(frames: int, seeds: int = 3, gap: float = 0.5, seed: int = 0):
    """Per-frame values (S, F) of planner A and reference R: a frame difficulty both share and
    per-seed noise; A is worse by ``gap`` on every frame. (No per-seed offset: with 3 seeds a
    bootstrap over seeds cannot see a seed-level spread, see the report.)"""
    rng = np.random.default_rng(seed)
    difficulty = rng.normal(0.0, 1.0, frames)
    a = 1.0 + gap + difficulty + rng.normal(0, 0.3, (seeds, frames))
    r = 1.0 + difficulty + rng.normal(0, 0.3, (seeds, frames))
    return ratio(a), ratio(r)


def test_the_difference_interval_holds_the_true_gap_and_shrinks_with_more_frames():
    widths = []
    for frames in (200, 3200):
        a, r = _planners(frames)
        d = difference_interval(a, r, n_boot=1000, seed=1)
        lo, hi = d["ci"]
        assert lo < 0.5 < hi and d["value"] == pytest.approx(0.5, abs=0.1)
        widths.append(hi - lo)
    # the spread falls as 1/sqrt(F): 16x the frames, about a quarter of the width
    assert widths[1] < 0.35 * widths[0]


def test_identical_planners_have_a_difference_interval_around_zero():
    a, _ = _planners(300)
    d = difference_interval(a, a, n_boot=1000, seed=0)
    assert d["value"] == 0.0 and d["ci"][0] <= 0.0 <= d["ci"][1]
    one = ratio(a.parts[0][0][:1])  # one seed each: the shared frame draw makes every replicate 0 exactly
    assert difference_interval(one, one, n_boot=200)["ci"] == [0.0, 0.0]


def test_seeded_and_deterministic():
    a, r = _planners(100)
    assert difference_interval(a, r, seed=3) == difference_interval(a, r, seed=3)
    assert interval(a, n_boot=500, seed=3) != interval(a, n_boot=500, seed=4)


def test_the_bootstrap_spread_of_a_mean_is_its_standard_error():
    x = np.random.default_rng(0).normal(2.0, 1.5, 400)
    reps = replicates([ratio(x)], n_boot=4000, seed=0)[0]
    assert reps.std() == pytest.approx(x.std() / np.sqrt(len(x)), rel=0.1)
    assert point(ratio(x)) == {"value": pytest.approx(x.mean()), "std": None, "seeds": 1}


def test_mean_and_std_over_seeds():
    x = np.array([[1.0, 1.0], [2.0, 2.0], [4.0, 4.0]])  # seed means 1, 2, 4
    p = point(ratio(x))
    assert p["value"] == pytest.approx(7 / 3) and p["std"] == pytest.approx(np.std([1, 2, 4], ddof=1)) and p["seeds"] == 3


def test_a_rate_with_few_positive_frames_drops_empty_replicates():
    hit = np.zeros(20)
    hit[0] = 1.0
    given = np.zeros(20)
    given[:2] = 1.0  # 2 conditioning frames: P(hit | given) = 1/2
    est = ratio(hit, given)
    res = interval(est, n_boot=500, seed=0)
    assert res["value"] == pytest.approx(0.5)
    assert 0 < res["replicates"] < 500  # some draws hold neither conditioning frame
    assert res["ci"][0] >= 0.0 and res["ci"][1] <= 1.0


def test_a_combination_of_two_rates():
    # balanced score 0.5 + 0.5 * recall - 0.5 * false-brake rate, with recall 1 and rate 0.5
    x = np.array([[1.0, 1.0, 0.0]])
    est = Estimand(((x, np.array([[1.0, 0, 0]])), (x, np.array([[0, 1.0, 1.0]]))), (0.5, -0.5), 0.5)
    assert point(est)["value"] == pytest.approx(0.75)
    with pytest.raises(ValueError, match="one \\(S, F\\) shape"):
        Estimand(((x, np.ones((1, 4))),), (1.0,))
