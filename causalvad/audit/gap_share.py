"""How much of the plain → control gap a candidate (SCIS, a heuristic) closes, with an interval.

For one audit metric m, the plain planner P, a candidate C and the item's control K (the
interventional control for causes and agent-borne suites, the oracle for the rest:
``eval.family_bite.ITEM_GROUPS``):

    share = (m(P) − m(C)) / (m(P) − m(K))

1 = the candidate does what the control does, 0 = nothing, < 0 = it moves away from the control,
> 1 = past it; the sign convention needs no direction (it cancels). Each m is the mean over a
planner's seeds. The interval is the percentile interval of the share over hierarchical bootstrap
replicates (``eval.bootstrap.replicates``): the frames or pairs are drawn once for all three
planners (they were scored on the same ones), each planner's seeds on their own. Replicates whose
gap m(P) − m(K) is 0 are left out. Where the gap's own 95 % interval holds 0 there is no gap to
close and the share means little: ``gap_established`` says so.

Imports: audit.run (the audits), audit.estimands and eval.bootstrap.
"""

from __future__ import annotations

import numpy as np

from causalvad.audit.estimands import align_keys, metric_data, stack_seeds
from causalvad.audit.run import Audit, load_audit
from causalvad.eval.bootstrap import DEFAULT_CONFIDENCE, DEFAULT_REPLICATES, percentile_interval, point, replicates


def gap_share(audits: dict, metric_id: str, plain: str, candidate: str, control: str,
              n_boot: int = DEFAULT_REPLICATES, seed: int = 0, confidence: float = DEFAULT_CONFIDENCE) -> dict | None:
    """``audits``: {planner: [Audit or AUDIT.json path, one per seed]} holding the three planners.

    Returns {'metric', 'plain', 'candidate', 'control', 'share', 'ci': [lo, hi], 'gap',
    'gap_ci', 'gap_established', 'replicates', 'frames'}; None where a planner lacks the metric."""
    names = (plain, candidate, control)
    loaded = {n: [a if isinstance(a, Audit) else load_audit(a) for a in audits[n]] for n in names}
    try:
        flat = [(n, metric_data(a.arrays, metric_id)) for n in names for a in loaded[n]]
    except KeyError:
        return None
    aligned = align_keys([d for _, d in flat])
    est = {n: stack_seeds([d for (m, _), d in zip(flat, aligned) if m == n]) for n in names}
    value = {n: point(e)["value"] for n, e in est.items()}
    reps = replicates([est[plain], est[candidate], est[control]], n_boot, seed)
    gap_reps = reps[0] - reps[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        share_reps = np.where(gap_reps != 0, (reps[0] - reps[1]) / gap_reps, np.nan)
    gap = value[plain] - value[control]
    share = (value[plain] - value[candidate]) / gap if gap != 0 else None
    gap_ci = percentile_interval(gap_reps, confidence)["ci"]
    established = gap_ci[0] is not None and (gap_ci[0] > 0 or gap_ci[1] < 0)
    return {"metric": metric_id, "plain": plain, "candidate": candidate, "control": control,
            "share": share, "ci": percentile_interval(share_reps, confidence)["ci"], "gap": gap, "gap_ci": gap_ci,
            "gap_established": bool(established), "replicates": int(np.isfinite(share_reps).sum()),
            "frames": aligned[0].frames()}


def family_gap_shares(audits: dict, bite: dict, candidates: list[str], n_boot: int = DEFAULT_REPLICATES,
                      seed: int = 0, confidence: float = DEFAULT_CONFIDENCE) -> dict:
    """{group: {candidate: [gap_share of each item of ``bite`` (``eval.family_bite.family_bite``)]}}:
    every item against the control that judges it, on the metric that judged it."""
    out = {}
    for group, g in bite["groups"].items():
        out[group] = {c: [s for s in (gap_share(audits, it["metric"], bite["reference"], c, g["control"], n_boot, seed,
                                                confidence) for it in g["items"]) if s is not None]
                      for c in candidates}
    return out


def gap_share_lines(shares: dict) -> list[str]:
    """One line per candidate and item: the share, its interval, and whether there was a gap."""
    lines = ["share of the plain -> control gap closed (1 = as the control, 0 = as plain; 95 % interval):"]
    for group, by_candidate in shares.items():
        for candidate, items in by_candidate.items():
            for s in items:
                share = "n/a" if s["share"] is None else f"{s['share']:+.2f}"
                lo, hi = s["ci"]
                ci = "" if lo is None else f" [{lo:+.2f}, {hi:+.2f}]"
                note = "" if s["gap_established"] else "  (no gap: the control's interval holds the plain value)"
                lines.append(f"  {group:<13} {candidate:<24} {s['metric']:<44} {share}{ci}{note}")
    return lines
