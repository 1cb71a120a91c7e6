"""Verdicts: does the world bite (oracle vs VAD), and which of the paper's claims reproduce.

Both read ``compare_audits``' result (``causalvad.audit.compare``): per metric id and planner, the
mean over seeds and the 95 % hierarchical-bootstrap interval of the paired difference
(planner − reference), the reference being VAD.

An item (one metric on one split or intervention) is
  ``better``  when the difference's interval lies wholly on the claimed side of 0,
  ``worse``   when it lies wholly on the other side,
  ``no difference detected`` otherwise (the interval holds 0).

The testbed bites (issue 9) when the oracle is ``better`` than VAD on at least
``MIN_SUITES`` (4) of the 5 counterfactual suites by the balanced event score (where a suite has
one class of frame only, the rate of that class: ``suite_item``), or on at least 4 of
the 5 causal interventions by the response error, **and** on at least ``MIN_SPURIOUS`` (3)
spurious interventions by the sensitivity. The balanced score (mean of brake recall and
1 − false-brake rate) cannot be won by braking more often.

Neither is judged with fewer than ``MIN_SEEDS`` (3) seeds per planner: with one seed the interval
holds the frames' noise only, and two trainings of the same model differ by more than that. Such
a verdict reads ``not judged (1 seed; 3 needed)`` (``not_judged``), and no printout puts it in
bold or words it as an outcome.

A paper claim (CausalVAD vs VAD) is
  ``reproduced``      when at least half of its items are ``better`` and none is ``worse``;
  ``not reproduced``  when more items are ``worse`` than ``better``, or, for a claim the paper
                      states with a size (L2: −27 %), when the interval of the difference excludes
                      that size scaled to our VAD's value;
  ``inconclusive``    otherwise (the intervals hold 0 and do not rule the paper's size out).
"""

from __future__ import annotations

SUITES = ("cf_empty_intersection", "cf_midblock_brake", "cf_jaywalk", "cf_cones_alone", "cf_cut_in")
CAUSAL = ("jaywalker", "lead_braking", "cut_in", "crossing_traffic", "crosswalk_pedestrian")
SPURIOUS = ("crosswalk_paint", "empty_junction", "cones_off_route", "barriers_off_route", "parked_cars",
            "sidewalk_pedestrians", "weather")
MIN_SUITES = 4
MIN_SPURIOUS = 3
MIN_SEEDS = 3  # below it the interval holds frame noise only: two trainings differ by more than that

def not_judged(seeds: int) -> str:
    """The verdict below ``MIN_SEEDS``: 'not judged (1 seed; 3 needed)'."""
    return f"not judged ({seeds} seed{'s' if seeds != 1 else ''}; {MIN_SEEDS} needed)"


def is_judged(verdict: str) -> bool:
    """Whether a verdict string is an outcome (not 'not judged ...' nor 'not measured')."""
    return not verdict.startswith("not judged") and verdict != "not measured"


def shown(verdict: str) -> str:
    """A verdict for markdown: bold when it is an outcome, plain when not judged or not measured."""
    return f"**{verdict}**" if is_judged(verdict) else verdict


def bite_verdict(testbed: dict) -> str:
    """'the testbed bites' / 'the testbed does not bite', or ``not_judged`` below ``MIN_SEEDS``."""
    if not testbed.get("judged"):
        return not_judged(int(testbed.get("seeds") or 0))
    return "the testbed bites" if testbed["bites"] else "the testbed does not bite"


# metric id -> +1 when higher is better, -1 when lower is better
HIGHER, LOWER = 1, -1


def item(comparison: dict, metric_id: str, planner: str, direction: int) -> dict | None:
    """{'metric', 'value', 'reference_value', 'diff', 'ci', 'outcome'} of ``planner`` against the
    comparison's reference on one metric; None where either lacks the metric."""
    row = comparison["metrics"].get(metric_id) or {}
    cell, ref = row.get(planner), row.get(comparison["reference"])
    if cell is None or ref is None or cell.get("diff") is None:
        return None
    lo, hi = cell["diff"]["ci"]
    outcome = "no difference detected"
    if lo is not None and hi is not None:
        signed = (lo * direction, hi * direction)
        if min(signed) > 0:
            outcome = "better"
        elif max(signed) < 0:
            outcome = "worse"
    return {"metric": metric_id, "value": cell["mean"], "reference_value": ref["mean"], "diff": cell["diff"]["value"],
            "ci": [lo, hi], "outcome": outcome, "frames": cell.get("frames")}


def _items(comparison: dict, planner: str, ids_directions) -> list[dict]:
    return [it for it in (item(comparison, mid, planner, d) for mid, d in ids_directions) if it is not None]


def _finite(x) -> bool:
    return x is not None and x == x and abs(x) != float("inf")


def suite_item(comparison: dict, suite: str, planner: str) -> dict | None:
    """The balanced event score of ``suite``; where the suite holds one class of frame only (no
    expert braking in ``cf_empty_intersection``; nothing but braking in some ``cf_jaywalk``
    draws) the score is undefined and the rate of the class present stands in: the false-brake
    rate (lower is better) or the brake recall (higher is better)."""
    for metric, direction in (("balanced_event_score", HIGHER), ("false_brake_rate", LOWER), ("brake_recall", HIGHER)):
        found = item(comparison, f"events/{suite}/{metric}", planner, direction)
        if found is not None and all(_finite(found[k]) for k in ("value", "reference_value", "diff")):
            return found
    return None


def testbed_bites(comparison: dict, control: str = "Oracle") -> dict:
    """Whether the positive control beats the reference beyond the 95 % interval (see the module doc)."""
    suites = [it for it in (suite_item(comparison, s, control) for s in SUITES) if it is not None]
    causal = _items(comparison, control, [(f"pairs/{c}/response_error", LOWER) for c in CAUSAL])
    spurious = _items(comparison, control, [(f"pairs/{s}/spurious_sensitivity", LOWER) for s in SPURIOUS])
    won = {name: sum(it["outcome"] == "better" for it in items) for name, items in
           (("suites", suites), ("causal", causal), ("spurious", spurious))}
    bites = (won["suites"] >= MIN_SUITES or won["causal"] >= MIN_SUITES) and won["spurious"] >= MIN_SPURIOUS
    seeds = min(comparison["seeds"].get(control, 0), comparison["seeds"].get(comparison["reference"], 0))
    return {"control": control, "reference": comparison["reference"], "bites": bool(bites),
            "judged": seeds >= MIN_SEEDS, "seeds": seeds,
            "better": won, "of": {"suites": len(suites), "causal": len(causal), "spurious": len(spurious)},
            "needed": {"suites_or_causal": MIN_SUITES, "spurious": MIN_SPURIOUS},
            "items": {"suites": suites, "causal": causal, "spurious": spurious}}


# The paper's claims the audit can test: (name, [(metric id, direction)], relative size or None).
CLAIMS = (
    ("lower open-loop L2 on val (paper: 0.74 -> 0.54 m, -27 %)", [("events/val/l2", LOWER)], -0.27),
    ("less reliance on ego status (plan moves less when the ego velocity is zeroed)",
     [("reliance/ego_velocity_zero", LOWER)], None),
    ("responds to causes (lower response error on the causal interventions)",
     [(f"pairs/{c}/response_error", LOWER) for c in CAUSAL], None),
    ("ignores correlates (lower sensitivity to the spurious interventions)",
     [(f"pairs/{s}/spurious_sensitivity", LOWER) for s in SPURIOUS], None),
    ("generalises to counterfactual scenes (higher balanced event score on the suites)", "suites", None),
)


# The paper's closed-loop claims, on ``sim.compare.as_comparison`` of the closed-loop runs (metric
# ids 'closed_loop/<metric>'); sizes are the paper's relative gains over VAD-tiny.
CLOSED_LOOP_CLAIMS = (
    ("higher closed-loop PDMS (paper, NAVSIM: 80.5 -> 87.2, +8.3 %)", [("closed_loop/pdms", HIGHER)], 87.2 / 80.5 - 1),
    ("higher driving score (paper, Bench2Drive: 42.73 -> 49.83, +16.6 %)", [("closed_loop/driving_score", HIGHER)],
     49.83 / 42.73 - 1),
    ("higher success rate (paper, Bench2Drive: 14.18 -> 19.42 %, +37 %)", [("closed_loop/success_rate", HIGHER)],
     19.42 / 14.18 - 1),
)

# The paper's zero-shot claim under ego-velocity noise, for runs that read the ego velocity as 0
# (the paper drives them on another simulator; a shifted world is ours, the default world a weaker test).
ZERO_SHOT_CLAIMS = (
    ("higher PDMS with the ego velocity read as 0 (paper, zero-shot x0: 47.1 -> 58.1, +23 %)",
     [("closed_loop/pdms", HIGHER)], 58.1 / 47.1 - 1),
)


def closed_loop_claims(perturbations: list):
    """The claims closed-loop runs can test, given each compared run's ego-velocity perturbation
    (DRIVE.json 'perturb'): CLOSED_LOOP_CLAIMS when none is perturbed, ZERO_SHOT_CLAIMS when every
    one reads the velocity as 0, else None (no claim of the paper's, or the runs read different ones)."""
    if all(p is None for p in perturbations):
        return CLOSED_LOOP_CLAIMS
    if all(p == {"factor": 0.0} for p in perturbations):
        return ZERO_SHOT_CLAIMS
    return None


def claim_verdicts(comparison: dict, planner: str = "CausalVAD", claims=CLAIMS) -> list[dict]:
    """One verdict per paper claim of ``claims`` with the items that decide it (see the module doc)."""
    out = []
    for name, ids, size in claims:
        if ids == "suites":
            items = [it for it in (suite_item(comparison, s, planner) for s in SUITES) if it is not None]
        else:
            items = _items(comparison, planner, ids)
        better = sum(it["outcome"] == "better" for it in items)
        worse = sum(it["outcome"] == "worse" for it in items)
        if not items:
            verdict = "not measured"
        elif worse > better:
            verdict = "not reproduced"
        elif worse == 0 and better * 2 >= len(items) and better > 0:
            verdict = "reproduced"
        else:
            verdict = "inconclusive"
        seeds = min(comparison["seeds"].get(planner, 0), comparison["seeds"].get(comparison["reference"], 0))
        if seeds < MIN_SEEDS and verdict != "not measured":
            verdict = not_judged(seeds)
        if verdict == "inconclusive" and size is not None and len(items) == 1:
            it = items[0]
            claimed = size * it["reference_value"]  # the paper's relative change at our VAD's value
            lo, hi = it["ci"]
            if lo is not None and hi is not None and not lo <= claimed <= hi:
                verdict = "not reproduced"
        out.append({"claim": name, "planner": planner, "reference": comparison["reference"], "verdict": verdict,
                    "better": better, "worse": worse, "seeds": seeds, "items": items})
    return out


def verdict_lines(verdicts: list[dict]) -> list[str]:
    """The printed verdicts: a heading naming the planner and its reference, one line per claim."""
    if not verdicts:
        return []
    lines = [f"paper claims, {verdicts[0]['planner']} against {verdicts[0]['reference']}:"]
    return lines + [f"  {v['verdict']:<30} {v['claim']} ({v['better']} better, {v['worse']} worse of {len(v['items'])})"
                    for v in verdicts]
