"""The family bite on hand-made comparisons: each item judged by its own control, the bars, the seeds."""

from causalvad.eval.family_bite import AGENT_SUITES, MAP_SUITES, family_bite, family_bite_lines
from causalvad.eval.verdicts import CAUSAL, SPURIOUS

BETTER_LOWER = (0.5, -0.5, [-0.8, -0.2])   # mean, diff to plain, interval: lower and certain
BETTER_HIGHER = (0.9, 0.2, [0.1, 0.3])
NOTHING = (1.0, 0.0, [-0.1, 0.1])


def _cell(mean, diff, ci):
    return {"mean": mean, "std": None, "frames": 10, "diff": {"value": diff, "ci": ci}}


def _comparison(cells: dict, seeds: int = 3) -> dict:
    """cells: metric id -> {planner: (mean, diff, ci)}; Plain is the reference."""
    metrics = {mid: {"Plain": _cell(1.0, 0.0, [0.0, 0.0]), **{p: _cell(*v) for p, v in row.items()}} for mid, row in cells.items()}
    planners = ["Plain", "Interventional", "Oracle"]
    return {"reference": "Plain", "planners": planners, "metrics": metrics, "seeds": {p: seeds for p in planners}}


def _world(causes_won: int, agent_suites_won: int, spurious_won: int, swap_controls: bool = False) -> dict:
    """Interventional wins the first `causes_won` causes and `agent_suites_won` suites, the oracle the
    first `spurious_won` spurious items; with swap_controls the other control wins them instead."""
    causal, spurious = ("Oracle", "Interventional") if swap_controls else ("Interventional", "Oracle")
    cells = {}
    for i, c in enumerate(CAUSAL):
        cells[f"pairs/{c}/response_error"] = {causal: BETTER_LOWER if i < causes_won else NOTHING, spurious: NOTHING}
    for i, s in enumerate(AGENT_SUITES):
        cells[f"events/{s}/balanced_event_score"] = {causal: BETTER_HIGHER if i < agent_suites_won else NOTHING,
                                                     spurious: NOTHING}
    for i, s in enumerate(SPURIOUS):
        cells[f"pairs/{s}/spurious_sensitivity"] = {spurious: BETTER_LOWER if i < spurious_won else NOTHING, causal: NOTHING}
    for s in MAP_SUITES:
        cells[f"events/{s}/balanced_event_score"] = {spurious: BETTER_HIGHER, causal: NOTHING}
    return cells


def test_the_bar_is_four_causes_two_agent_suites_and_three_spurious():
    bite = family_bite(_comparison(_world(4, 2, 3)), interventional="Interventional", oracle="Oracle")
    assert bite["bites"] and bite["judged"]
    assert {g: (v["better"], v["of"]) for g, v in bite["groups"].items()} == {
        "causes": (4, 5), "agent_suites": (2, 3), "spurious": (3, 7), "map_suites": (2, 2)}
    for short in ((3, 2, 3), (4, 1, 3), (4, 2, 2)):
        assert not family_bite(_comparison(_world(*short)), "Interventional", "Oracle")["bites"], short


def test_each_item_is_judged_by_its_own_control_only():
    # the oracle winning the causes and the interventional control the spurious items bites nothing
    bite = family_bite(_comparison(_world(5, 3, 7, swap_controls=True)), interventional="Interventional", oracle="Oracle")
    assert not bite["bites"]
    assert bite["groups"]["causes"]["better"] == 0 and bite["groups"]["spurious"]["better"] == 0
    assert bite["groups"]["causes"]["control"] == "Interventional" and bite["groups"]["spurious"]["control"] == "Oracle"


def test_below_three_seeds_the_bite_is_not_judged_and_says_so():
    comparison = _comparison(_world(5, 3, 7))
    comparison["seeds"]["Oracle"] = 1
    bite = family_bite(comparison, interventional="Interventional", oracle="Oracle")
    assert bite["bites"] and not bite["judged"] and bite["seeds"] == 1
    text = "\n".join(family_bite_lines(bite))
    assert "not judged (1 seed" in text and "bites for this family" not in text


def test_a_control_that_was_not_compared_is_named():
    import pytest

    with pytest.raises(KeyError, match="interventional control 'IV'"):
        family_bite(_comparison(_world(4, 2, 3)), interventional="IV", oracle="Oracle")
