"""The causal audit's part of report.md: the audit tables, the testbed check, the verdicts and
both worlds' statistics side by side. Reads only tables.json's ``audit``, ``testbed``,
``verdicts`` and ``world_compare`` blocks."""

from __future__ import annotations

from causalvad.eval.verdicts import CAUSAL, MIN_SEEDS, SPURIOUS, SUITES, bite_verdict, shown
from causalvad.world.stats import format_world_stats_compare

RELIANCE = (("agents_swap", "agents swapped"), ("agents_zero", "agents zeroed"), ("map_swap", "map swapped"),
            ("map_zero", "map zeroed"), ("ego_velocity_zero", "ego velocity x0"))


def _num(x, digits: int = 3) -> str:
    return "–" if x is None or x != x else f"{x:.{digits}f}"


def _cell(entry: dict | None, reference: str, planner: str) -> str:
    if entry is None:
        return "–"
    text = _num(entry["mean"]) + (f" ± {_num(entry['std'])}" if entry.get("std") is not None else "")
    diff = entry.get("diff")
    if diff is not None and planner != reference and diff["value"] == diff["value"]:
        lo, hi = diff["ci"]
        text += f" (Δ {diff['value']:+.3f} [{_num(lo)}, {_num(hi)}])"
    return text


def _table(comparison: dict, columns: list[tuple[str, str]]) -> list[str]:
    """Planner rows, one column per (metric id, label); the frame / pair count in each header."""
    metrics, ref = comparison["metrics"], comparison["reference"]
    columns = [(mid, label) for mid, label in columns if mid in metrics]
    if not columns:
        return ["(not measured)"]
    heads = []
    for mid, label in columns:
        frames = {c.get("frames") for c in metrics[mid].values()}
        heads.append(f"{label} (n={'/'.join(str(f) for f in sorted(frames, key=str))})")
    lines = ["| planner | " + " | ".join(heads) + " |", "|---|" + "---|" * len(columns)]
    for planner in comparison["planners"]:
        cells = [_cell(metrics[mid].get(planner), ref, planner) for mid, _ in columns]
        if all(c == "–" for c in cells):
            continue
        seeds = comparison["seeds"].get(planner, 1)
        lines.append(f"| {planner} ({seeds} seed{'s' if seeds > 1 else ''}) | " + " | ".join(cells) + " |")
    return lines


def audit_lines(tables: dict) -> list[str]:
    """The markdown lines of the audit section (empty when tables.json has no audit)."""
    comparison = tables.get("audit")
    if not comparison:
        return []
    ref = comparison["reference"]
    lines = [
        "## Table 8: The causal audit (reference: " + ref + ")",
        "",
        f"Each cell: mean ± std over seeds, then (Δ = planner − {ref}, and its 95 % hierarchical bootstrap interval: "
        "frames or pairs resampled jointly for both planners, seeds resampled per planner). Final checkpoints. "
        "n = frames or pairs scored.",
        "",
        "### 8a: Balanced event score (mean of brake recall and 1 − false-brake rate; higher is better)",
        "",
        *_table(comparison, [(f"events/{s}/balanced_event_score", s) for s in ("val", *SUITES)]),
        "",
        "### 8b: Events on val",
        "",
        *_table(comparison, [(f"events/val/{m}", label) for m, label in (
            ("brake_recall", "brake recall"), ("false_brake_rate", "false-brake rate"),
            ("keyframe_l2", "key-frame L2 (m)"), ("l2", "L2, mean of 6 steps (m)"))]),
        "",
        "### 8c: Causal interventions: response error ‖Δplan − Δexpert‖, mean over the 6 steps (m, lower is better)",
        "",
        *_table(comparison, [(f"pairs/{c}/response_error", c) for c in CAUSAL]),
        "",
        "### 8d: Causal interventions: response ratio, mean ‖Δplan‖ / mean ‖Δexpert‖ over the 6 steps (ideal 1)",
        "",
        *_table(comparison, [(f"pairs/{c}/response_ratio", c) for c in CAUSAL]),
        "",
        "### 8e: Spurious interventions: sensitivity, mean ‖Δplan‖ over the 6 steps (m, ideal 0)",
        "",
        *_table(comparison, [(f"pairs/{s}/spurious_sensitivity", s) for s in SPURIOUS]),
        "",
        "### 8f: Reliance on each input: plan displacement (m) on val when it is swapped with another scene's, or zeroed",
        "",
        *_table(comparison, [(f"reliance/{k}", label) for k, label in RELIANCE]),
        "",
    ]
    testbed = tables.get("testbed")
    if testbed:
        won, of, need = testbed["better"], testbed["of"], testbed["needed"]
        lines += [
            "## Does the testbed bite?",
            "",
            f"The positive control ({testbed['control']}: VAD trained on the decorrelated world) beats {testbed['reference']} "
            f"beyond the 95 % interval on **{won['suites']} of {of['suites']}** counterfactual suites (balanced event score), "
            f"**{won['causal']} of {of['causal']}** causal interventions (response error) and **{won['spurious']} of "
            f"{of['spurious']}** spurious interventions (sensitivity). Needed: {need['suites_or_causal']} suites or causes, "
            f"and {need['spurious']} spurious. Verdict: {shown(bite_verdict(testbed))}"
            + ("." if testbed.get("judged") else ": one seed's interval holds the frames' noise only."),
            "",
        ]
    verdicts = tables.get("verdicts")
    if verdicts:
        lines += ["## The paper's claims (CausalVAD against VAD)", "", "| claim | verdict | items better / worse / total | deciding numbers |",
                  "|---|---|---|---|"]
        for v in verdicts:
            numbers = "; ".join(f"{it['metric'].split('/', 1)[1]}: Δ {it['diff']:+.3f} [{_num(it['ci'][0])}, {_num(it['ci'][1])}]"
                                for it in v["items"][:3])
            more = f" (+{len(v['items']) - 3} more in tables.json)" if len(v["items"]) > 3 else ""
            lines.append(f"| {v['claim']} | {shown(v['verdict'])} | {v['better']} / {v['worse']} / {len(v['items'])} | {numbers}{more} |")
        lines.append("")
    lines += family_lines(tables.get("family"))
    compared = tables.get("world_compare")
    if compared:
        lines += ["## The default world beside the oracle world (`causalvad world-stats --data A --compare B`)", "",
                  "The marginals match and the confounding correlations are gone:", "", "```",
                  format_world_stats_compare(compared), "```", ""]
    return lines


def family_lines(families: dict | None) -> list[str]:
    """Each family's bite against its two controls and the gap shares of its SCIS version (and, with
    --full, VAD's heuristics) (tables.json ``family``)."""
    if not families:
        return []
    lines = ["## Each family's bite, every item judged by the control that can refute it", "",
             "The interventional control (trained with do()-pairs of the train SCM) judges the causes and the "
             "agent-borne suites; the oracle (trained on the exposure-preserving decorrelated world) judges the "
             "spurious interventions and the map-borne suites (docs/audit.md). A gap share is (plain − SCIS) / "
             "(plain − control): 1 = SCIS does what the control does, 0 = nothing; 95 % interval.", ""]
    for family, block in families.items():
        bite, names = block["bite"], block["planners"]
        lines += [f"### {family}: plain {names['plain']}, interventional {names['interventional']}, oracle {names['oracle']}", "",
                  "| items | judged by | control better on | needed |", "|---|---|---|---|"]
        for group, g in bite["groups"].items():
            lines.append(f"| {group.replace('_', ' ')} | {g['control']} | {g['better']} of {g['of']} | "
                         f"{'–' if g['needed'] is None else g['needed']} |")
        if bite["judged"]:
            verdict = "**the testbed bites**" if bite["bites"] else "**the testbed does not bite**"
        else:
            verdict = (f"not judged ({bite['seeds']} seed{'s' if bite['seeds'] != 1 else ''}; {MIN_SEEDS} needed); "
                       f"as measured the bars are {'met' if bite['bites'] else 'not met'}")
        lines += ["", f"Verdict for {family}: {verdict}.", ""]
        shares = [(group, candidate, sh) for group, by in block["gap_shares"].items() for candidate, items in by.items()
                  for sh in items]
        if shares:
            lines += [f"The share of each gap closed by {', '.join(block['candidates'])}:", "",
                      "| items | metric | planner | share | 95 % interval | gap |", "|---|---|---|---|---|---|"]
            for group, candidate, sh in shares:
                lo, hi = sh["ci"]
                interval = "–" if lo is None else f"[{lo:+.2f}, {hi:+.2f}]"
                share = "–" if sh["share"] is None else f"{sh['share']:+.2f}"
                gap = "established" if sh["gap_established"] else "none (the gap's interval holds 0)"
                lines.append(f"| {group.replace('_', ' ')} | {sh['metric']} | {candidate} | {share} | {interval} | {gap} |")
            lines.append("")
    return lines
