"""`causalvad agent-use`: does a trained planner read the agents in front of it (``agent_use.py``)?"""

from __future__ import annotations

DESCRIPTION = (
    "The agent-use diagnosis of one trained run, per split: the ego-agent attention's share on the object queries "
    "matched to ground-truth agents (beside the share uniform attention would give, its entropy and largest weight), "
    "and how far the plan moves (m) when those matched agents' queries are zeroed at the agents_before_planning "
    "site. Means with 95 % scene-bootstrap intervals. A planner that reads the agents puts more than the uniform "
    "share on them and moves when they are removed. With --probe-frames, ridge probes fit on train say whether the "
    "agent queries entering planning hold the agents' position, speed and braking at all (R^2 on each split). "
    "Scores the run's final last.pt."
)


def add_agent_use_command(sub) -> None:
    p = sub.add_parser("agent-use", help="does the planner attend to (and use) the true agents? attention share and removal",
                       description=DESCRIPTION)
    p.add_argument("--checkpoint", required=True, help="run folder (its last.pt) or .pt file")
    p.add_argument("--data", required=True, help="world store folder")
    p.add_argument("--splits", nargs="+", default=["val", "cf_midblock_brake"], help="splits to diagnose (default: val cf_midblock_brake)")
    p.add_argument("--limit", type=int, default=0, help="first N frames of each split (0 = all)")
    p.add_argument("--pairs", default=None, help="paired-intervention folder (causalvad interventions): add the site mediation of each")
    p.add_argument("--interventions", nargs="+", default=None, help="with --pairs: these interventions only (default: all)")
    p.add_argument("--probe-frames", type=int, default=0,
                   help="also probe what the agent queries entering planning hold (agent_probe.py): ridge regressions "
                        "fit on the first N train frames, R^2 on each split (0 = no probe; 2000 is plenty)")
    p.add_argument("--max-dist", type=float, default=2.0, help="m: centre distance within which a prediction matches a GT agent")
    p.add_argument("--out", default=None, help="JSON file for the summaries")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(handler=_cmd_agent_use)


def format_agent_use(name: str, summaries: dict) -> str:
    from causalvad.audit.compare import fmt_number

    cols = ("share_matched", "uniform_share", "entropy", "max_weight", "removed_m", "lead_weight")
    lines = [f"agent use of {name} (mean [95 % scene-bootstrap interval]; removed_m over frames with a matched agent; "
             "lead_weight: Q x the weight on the lead ahead in the ego's lane, 1 = uniform, over frames with a matched lead)",
             f"{'split':<22}{'frames':>7}{'matched':>9}" + "".join(f"{c:>26}" for c in cols)]
    for split, s in summaries.items():
        cells = "".join(f"{fmt_number(s[c]['value'])} [{fmt_number(s[c]['ci'][0])}, {fmt_number(s[c]['ci'][1])}]".rjust(26) for c in cols)
        lines.append(f"{split:<22}{s['frames']:>7}{s['mean_matched']:>9.2f}{cells}")
    return "\n".join(lines)


def format_mediation(name: str, summaries: dict, kinds: dict) -> str:
    from causalvad.audit.compare import fmt_number
    from causalvad.audit.mediation import MEDIATION_KEYS

    lines = [f"which planning site carries the response of {name} to each intervention (m; carried_by: share of the "
             "response gone when that site is held at the factual arm; mean [95 % pair-bootstrap interval])",
             f"{'intervention':<22}{'kind':>9}{'pairs':>7}" + "".join(f"{c:>26}" for c in MEDIATION_KEYS)]
    for intervention, s in summaries.items():
        cells = "".join(f"{fmt_number(s[c]['value'])} [{fmt_number(s[c]['ci'][0])}, {fmt_number(s[c]['ci'][1])}]".rjust(26)
                        for c in MEDIATION_KEYS)
        lines.append(f"{intervention:<22}{kinds[intervention]:>9}{s['pairs']:>7}{cells}")
    return "\n".join(lines)


def format_probe(name: str, probe: dict) -> str:
    from causalvad.audit.agent_probe import FEATURE_KINDS, PROBE_TARGETS
    from causalvad.audit.compare import fmt_number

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


def _intervention_kinds(pairs_dir, names) -> dict:
    """{intervention: kind} of ``names`` (None: every intervention of ``pairs_dir``), checked before any work."""
    from causalvad.audit.pair_store import list_interventions

    if pairs_dir is None:
        if names:
            raise ValueError("--interventions needs --pairs (the paired-intervention folder)")
        return {}
    available = {i.name: i.kind for i in list_interventions(pairs_dir)}
    unknown = [n for n in names or () if n not in available]
    if unknown:
        raise ValueError(f"--interventions {' '.join(unknown)}: not in {pairs_dir} (it holds {', '.join(available)})")
    return {n: available[n] for n in (names or available)}


def _mediation(model, pairs_dir, kinds: dict, seed: int, progress: bool) -> dict:
    """{intervention: summarize_mediation(...)} for each intervention of ``kinds``."""
    from causalvad.audit.mediation import site_mediation, summarize_mediation
    from causalvad.data.store import open_store
    from pathlib import Path

    summaries = {}
    for name in kinds:
        arrays = site_mediation(model, open_store(pairs_dir, name), str(Path(pairs_dir) / name), progress=progress)
        summaries[name] = summarize_mediation(arrays, seed=seed)
    return summaries


def _cmd_agent_use(args) -> int:
    import json

    from causalvad.atomic import atomic_write_text
    from causalvad.audit.agent_use import agent_use, summarize_agent_use
    from causalvad.data.store import open_store
    from pathlib import Path

    from causalvad.engine.inference import load_trained

    if args.probe_frames < 0:
        raise ValueError(f"--probe-frames is {args.probe_frames}; expected 0 (no probe) or a number of train frames")
    if args.max_dist <= 0:
        raise ValueError(f"--max-dist is {args.max_dist}; expected a distance > 0 (m)")
    kinds = _intervention_kinds(args.pairs, args.interventions)
    checkpoint = Path(args.checkpoint)
    checkpoint = checkpoint / "last.pt" if checkpoint.is_dir() else checkpoint
    model, _, _ = load_trained(checkpoint, device=args.device)
    summaries = {}
    for split in args.splits:
        arrays = agent_use(model, open_store(args.data, split), limit=args.limit, max_dist_m=args.max_dist, progress=not args.quiet)
        summaries[split] = summarize_agent_use(arrays, seed=args.seed)
    print(format_agent_use(str(checkpoint), summaries))
    result = {"checkpoint": str(checkpoint), "splits": summaries}
    if args.probe_frames:
        from causalvad.audit.agent_probe import agent_probe

        scored = {split: open_store(args.data, split) for split in args.splits}
        result["probe"] = agent_probe(model, open_store(args.data, "train"), scored, fit_limit=args.probe_frames,
                                      limit=args.limit, max_dist_m=args.max_dist, progress=not args.quiet)
        print(format_probe(str(checkpoint), result["probe"]))
    if kinds:
        result["mediation"] = _mediation(model, args.pairs, kinds, args.seed, not args.quiet)
        result["intervention_kinds"] = kinds
        print(format_mediation(str(checkpoint), result["mediation"], kinds))
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    return 0
