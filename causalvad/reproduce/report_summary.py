"""The head of report.md: what kind of run it is, its verdicts and the few numbers that decide them.

A reader opens report.md to learn whether the paper's claims held; the tables that back each
verdict follow below it. A smoke run (preset ``smoke``: a few training steps, to check that the
pipeline runs) says so before anything else, since its numbers say nothing about the methods.
Verdicts below ``eval.verdicts.MIN_SEEDS`` seeds read "not judged (1 seed; 3 needed)" and are not
bold (``eval.verdicts.shown``).

Reads only tables.json's blocks (``main``, ``testbed``, ``family``, ``verdicts``, ``closed_loop``) and its
``meta`` (``preset``, ``seeds``, ``checkpoints``).
"""

from __future__ import annotations

import math

from causalvad.eval.verdicts import MIN_SEEDS, bite_verdict, shown

SMOKE_PRESETS = ("smoke",)


def training_steps(meta: dict) -> list[int]:
    """The sorted distinct step counts of the checkpoints the report scores (``meta.checkpoints``)."""
    steps = {int(c["step"]) for runs in (meta.get("checkpoints") or {}).values() for c in runs
             if isinstance(c, dict) and c.get("step") is not None}
    return sorted(steps)


def smoke_lines(meta: dict) -> list[str]:
    """The warning a smoke report opens with (empty for any other preset)."""
    if meta.get("preset") not in SMOKE_PRESETS:
        return []
    steps = training_steps(meta)
    trained = (f"each model trained {steps[0]} step{'s' if steps[0] != 1 else ''}" if len(steps) == 1 else
               f"models trained {steps[0]}–{steps[-1]} steps" if steps else "models trained a few steps")
    warning = (f"> **Smoke run** (preset `{meta['preset']}`: {trained} on a tiny world). It checks that the pipeline "
               "runs end to end; its numbers say nothing about the methods. Use `--preset nano` (or larger) for results.")
    return [warning, ""]


def _l2(tables: dict, method: str) -> str | None:
    cell = (tables.get("main") or {}).get(method) or {}
    value = (cell.get("L2") or {}).get("avg")
    return None if value is None or math.isnan(value) else f"{method} {value:.3f} m"


def _driving(tables: dict, method: str) -> str | None:
    row = ((tables.get("closed_loop") or {}).get("closed_loop") or {}).get(method)
    if not row:
        return None
    ds, sr = (row.get("driving_score") or {}).get("mean"), (row.get("success_rate") or {}).get("mean")
    if ds is None or sr is None:
        return None
    return f"{method} DS {ds:.1f}, SR {100 * sr:.1f} %"


def summary_lines(tables: dict, meta: dict) -> list[str]:
    """The markdown lines of the summary: smoke warning, seeds, verdicts, headline numbers."""
    seeds = int(meta.get("seeds") or 1)
    lines = ["## Summary", "", *smoke_lines(meta)]
    if seeds < MIN_SEEDS:
        lines.append(f"- **{seeds} seed{'s' if seeds != 1 else ''} per planner**: nothing between the learned planners is "
                     f"judged ({MIN_SEEDS} seeds needed); `--seeds {MIN_SEEDS}` gives intervals over trainings.")
    else:
        lines.append(f"- {seeds} seeds per planner; verdicts by the 95 % interval of the paired difference.")
    testbed = tables.get("testbed")
    if testbed:
        lines.append(f"- Does the testbed bite ({testbed['control']} against {testbed['reference']})? "
                     f"{shown(bite_verdict(testbed))}.")
    for family, block in (tables.get("family") or {}).items():
        bite = block["bite"]
        met = {group: f"{g['better']}/{g['of']}" for group, g in bite["groups"].items() if g["needed"] is not None}
        outcome = (("bites" if bite["bites"] else "does not bite") if bite["judged"] else
                   f"not judged ({bite['seeds']} seed{'s' if bite['seeds'] != 1 else ''}; {MIN_SEEDS} needed)")
        lines.append(f"- The {family} family against its two controls (causes {met['causes']}, agent-borne suites "
                     f"{met['agent_suites']}, spurious {met['spurious']}): {'**' + outcome + '**' if bite['judged'] else outcome}.")
    for title, verdicts in (("The paper's claims (open loop and audit)", tables.get("verdicts")),
                            ("The paper's closed-loop claims", (tables.get("closed_loop") or {}).get("verdicts"))):
        if verdicts:
            lines.append(f"- {title}, {verdicts[0]['planner']} against {verdicts[0]['reference']}:")
            lines += [f"  - {v['claim']}: {shown(v['verdict'])}" for v in verdicts]
    l2 = [t for t in (_l2(tables, m) for m in ("VAD", "CausalVAD")) if t]
    if l2:
        lines.append("- Open-loop L2 avg on val (Table 1, VAD's protocol): " + "; ".join(l2) + ".")
    driving = [t for t in (_driving(tables, m) for m in ("VAD", "CausalVAD")) if t]
    if driving:
        lines.append("- Closed loop on val: " + "; ".join(driving) + " (DS on 0–100).")
    lines += ["", "The tables below hold every number; `tables.json` holds the same, with each verdict's items.", ""]
    return lines
