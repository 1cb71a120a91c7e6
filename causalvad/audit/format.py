"""The audit's results as readable text tables: value [interval] (count)."""

from __future__ import annotations

from causalvad.audit.compare import fmt_number
from causalvad.audit.mediation import MEDIATION_KEYS


def format_cell(entry: dict | None) -> str:
    if not entry:
        return "n/a"
    lo, hi = entry["ci"]
    return f"{fmt_number(entry['value'])} [{fmt_number(lo)}, {fmt_number(hi)}] ({entry['frames']})"


def format_audit(summary: dict) -> str:
    """The audit as readable tables: value [interval] (count)."""
    planner = summary["planner"]
    scored = planner.get("checkpoint_file") or planner["spec"]
    if planner.get("checkpoint_chosen"):
        scored += f", {planner['checkpoint_chosen']}"
    lines = [f"causal audit of {planner['spec']} (scored: {scored}), intervals {int(100 * summary['config']['confidence'])} %, "
             f"(n) = frames or pairs"]
    cols = ("brake_recall", "false_brake_rate", "balanced_event_score", "keyframe_l2")
    lines.append(f"\n{'split':<24}" + "".join(f"{c:<32}" for c in cols))
    for split, block in summary["events"].items():
        lines.append(f"{split:<24}" + "".join(f"{format_cell(block.get(c)):<32}" for c in cols))
        for key, groups in block.get("by", {}).items():
            for group, cell in groups.items():
                lines.append(f"  {key}={group:<20}"[:24].ljust(24) + "".join(f"{format_cell(cell.get(c)):<32}" for c in cols))
    if summary["pairs"]:
        lines.append(f"\n{'intervention':<24}{'kind':<10}{'response error (m)':<32}{'response ratio':<32}{'spurious sensitivity (m)':<32}")
        for name, block in summary["pairs"].items():
            lines.append(f"{name:<24}{block['kind']:<10}{format_cell(block.get('response_error')):<32}"
                         f"{format_cell(block.get('response_ratio')):<32}{format_cell(block.get('spurious_sensitivity')):<32}")
    rel = summary["reliance"]
    lines.append(f"\nreliance on {rel.get('split')} (plan displacement, m):")
    for note in ("skipped", "sites", "swaps_skipped"):
        if note in rel:
            lines.append(f"  {note.replace('_', ' ')}: {rel[note]}")
    for kind in ("agents_swap", "agents_zero", "map_swap", "map_zero", "ego_velocity_zero"):
        if kind in rel:
            lines.append(f"  {kind:<20} {format_cell(rel[kind])}")
    if "mediation" in summary:  # a file-only planner (audit.files): the reason it has none
        lines.append(f"\nmediation: {summary['mediation'].get('skipped', summary['mediation'])}")
    return "\n".join(lines)


def format_agent_use(name: str, summaries: dict) -> str:
    cols = ("share_matched", "uniform_share", "entropy", "max_weight", "removed_m", "lead_weight")
    lines = [f"agent use of {name} (mean [95 % scene-bootstrap interval]; removed_m over frames with a matched agent; "
             "lead_weight: Q x the weight on the lead ahead in the ego's lane, 1 = uniform, over frames with a matched lead)",
             f"{'split':<22}{'frames':>7}{'matched':>9}" + "".join(f"{c:>26}" for c in cols)]
    for split, s in summaries.items():
        cells = "".join(f"{fmt_number(s[c]['value'])} [{fmt_number(s[c]['ci'][0])}, {fmt_number(s[c]['ci'][1])}]".rjust(26) for c in cols)
        lines.append(f"{split:<22}{s['frames']:>7}{s['mean_matched']:>9.2f}{cells}")
    return "\n".join(lines)


# Printed names of the mediation columns (the JSON keys stay MEDIATION_KEYS): the audit's responses
# are means over the 6 steps, unlike `interventions`' expert response (the max over the steps).
MEDIATION_LABELS = {"expert_response": "mean expert response (m)", "response": "mean plan response (m)"}


def format_mediation(name: str, summaries: dict, kinds: dict) -> str:
    lines = [f"which planning site carries the response of {name} to each intervention (responses: ‖Δ‖ averaged over "
             "the 6 steps, m; carried_by: share of the response gone when that site is held at the factual arm; "
             "mean [95 % pair-bootstrap interval])",
             f"{'intervention':<22}{'kind':>9}{'pairs':>7}" + "".join(f"{MEDIATION_LABELS.get(c, c):>26}" for c in MEDIATION_KEYS)]
    for intervention, s in summaries.items():
        cells = "".join(f"{fmt_number(s[c]['value'])} [{fmt_number(s[c]['ci'][0])}, {fmt_number(s[c]['ci'][1])}]".rjust(26)
                        for c in MEDIATION_KEYS)
        lines.append(f"{intervention:<22}{kinds[intervention]:>9}{s['pairs']:>7}{cells}")
    return "\n".join(lines)


def format_probe(name: str, probe: dict) -> str:
    from causalvad.audit.agent_probe import FEATURE_KINDS, PROBE_TARGETS  # heavy: torch; only agent-use prints a probe

    fit = probe["fit"]
    lines = [f"what the agent path holds, {name}: R^2 of ridge probes fit on {fit['rows']} matched agents of the first "
             f"{fit['frames']} {fit['split']} frames, [95 % scene-bootstrap interval] (objects: the query entering motion; "
             "agents: the query entering planning; decoded: the model's own estimates of the same quantities)",
             f"{'split':<22}{'features':>9}" + "".join(f"{t:>24}" for t in PROBE_TARGETS)]
    for split, s in probe["splits"].items():
        for kind in FEATURE_KINDS:
            cells = (f"{fmt_number(c['r2'])} [{fmt_number(c['ci'][0])}, {fmt_number(c['ci'][1])}]".rjust(24)
                     for c in (s[kind][t] for t in PROBE_TARGETS))
            lines.append(f"{split:<22}{kind:>9}" + "".join(cells))
    return "\n".join(lines)
