"""`causalvad audit`: argument parsing and the printed summary."""

from __future__ import annotations

AUDIT_DESCRIPTION = (
    "The causal audit of one planner: brake recall / false-brake rate / balanced event score / key-frame L2 on val "
    "and every counterfactual suite, response error and ratio per causal intervention and sensitivity per spurious "
    "one (with --pairs), and reliance on the agent / map queries (through the model's planning sites) and on the "
    "ego velocity, each with its frame count and a bootstrap interval. A run is scored by its final last.pt, "
    "never a checkpoint selected on val (a legacy best.pt). Writes AUDIT.json and AUDIT.npz (the per-frame / per-pair arrays that "
    "causalvad.audit.compare.compare_audits needs to compare planners across seeds)."
)


def add_audit_commands(sub) -> None:
    p = sub.add_parser("audit", help="the causal audit: event metrics, paired interventions, reliance, with intervals",
                       description=AUDIT_DESCRIPTION)
    p.add_argument("--checkpoint", required=True, help="run folder (its last.pt) or .pt file, or constant-velocity | ego-mlp | expert")
    p.add_argument("--data", required=True, help="world store folder (val and the cf_* suites)")
    p.add_argument("--pairs", default=None, help="paired-intervention folder (pairs.json + one split per intervention)")
    p.add_argument("--splits", nargs="+", default=None, help="splits for the event metrics (default: val and every cf_* suite there)")
    p.add_argument("--by", action="append", default=[], metavar="KEY",
                   help="also split the event metrics by KEY (command, or any context key: intersection, road_type, ...); repeatable")
    p.add_argument("--limit", type=int, default=0, help="first N frames of each split and first N pairs of each intervention (0 = all)")
    p.add_argument("--out", required=True, help="AUDIT.json (its arrays go to the sibling AUDIT.npz)")
    p.add_argument("--figure", default=None, help="AUDIT.png: response error, sensitivity and event score with intervals")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replicates per interval")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap, the scene derangement and the ego-mlp baseline")
    p.add_argument("--decel-threshold", type=float, default=1.0, help="m/s: speed drop that counts as braking (the world's)")
    p.add_argument("--accel-eps", type=float, default=0.5, help="m/s^2: smaller accelerations do not count for key frames")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(handler=_cmd_audit)

    from causalvad.audit.compare_command import add_compare_command

    add_compare_command(sub)

    from causalvad.audit.agent_use_command import add_agent_use_command

    add_agent_use_command(sub)


def _cell(entry: dict | None) -> str:
    from causalvad.audit.compare import fmt_number  # here: parsing the command line stays light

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
        lines.append(f"{split:<24}" + "".join(f"{_cell(block.get(c)):<32}" for c in cols))
        for key, groups in block.get("by", {}).items():
            for group, cell in groups.items():
                lines.append(f"  {key}={group:<20}"[:24].ljust(24) + "".join(f"{_cell(cell.get(c)):<32}" for c in cols))
    if summary["pairs"]:
        lines.append(f"\n{'intervention':<24}{'kind':<10}{'response error (m)':<32}{'response ratio':<32}{'spurious sensitivity (m)':<32}")
        for name, block in summary["pairs"].items():
            lines.append(f"{name:<24}{block['kind']:<10}{_cell(block.get('response_error')):<32}"
                         f"{_cell(block.get('response_ratio')):<32}{_cell(block.get('spurious_sensitivity')):<32}")
    rel = summary["reliance"]
    lines.append(f"\nreliance on {rel.get('split')} (plan displacement, m):")
    for note in ("skipped", "sites", "swaps_skipped"):
        if note in rel:
            lines.append(f"  {note.replace('_', ' ')}: {rel[note]}")
    for kind in ("agents_swap", "agents_zero", "map_swap", "map_zero", "ego_velocity_zero"):
        if kind in rel:
            lines.append(f"  {kind:<20} {_cell(rel[kind])}")
    return "\n".join(lines)


def _display_name(spec: str) -> str:
    """A baseline's name, or the run folder's name (RUN for RUN/ and RUN/last.pt)."""
    from pathlib import Path

    path = Path(spec)
    return path.parent.name if path.suffix == ".pt" else (path.name or spec)


def _cmd_audit(args) -> int:
    from causalvad.audit.compare import compare_audits
    from causalvad.audit.figure import audit_figure
    from causalvad.audit.run import AuditConfig, run_audit, save_audit

    if args.figure is not None and not str(args.figure).lower().endswith(".png"):
        raise ValueError(f"--figure {args.figure}: expected a file name ending in .png")
    cfg = AuditConfig(decel_threshold=args.decel_threshold, accel_eps=args.accel_eps, bootstrap=args.bootstrap, seed=args.seed)
    audit = run_audit(args.checkpoint, args.data, pairs_dir=args.pairs, splits=args.splits, by=tuple(args.by),
                      limit=args.limit, cfg=cfg, device=args.device, progress=not args.quiet)
    npz = save_audit(args.out, audit)
    print(format_audit(audit.summary))
    print(f"wrote {args.out} and {npz}")
    if args.figure:
        name = _display_name(args.checkpoint)
        comparison = compare_audits({name: [audit]}, reference=name, n_boot=args.bootstrap, seed=args.seed)
        print(f"wrote {audit_figure(comparison, args.figure)}")
    return 0
