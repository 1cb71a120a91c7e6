"""`causalvad agent-use`: does a trained planner read the agents in front of it (``agent_use.py``)?"""

from __future__ import annotations

DESCRIPTION = (
    "The agent-use diagnosis of one trained run, per split: the ego-agent attention's share on the object queries "
    "matched to ground-truth agents (beside the share uniform attention would give, its entropy and largest weight), "
    "and how far the plan moves (m) when those matched agents' queries are zeroed at the agents_before_planning "
    "site. Means with 95 % scene-bootstrap intervals. A planner that reads the agents puts more than the uniform "
    "share on them and moves when they are removed. Scores the run's final last.pt."
)


def add_agent_use_command(sub) -> None:
    p = sub.add_parser("agent-use", help="does the planner attend to (and use) the true agents? attention share and removal",
                       description=DESCRIPTION)
    p.add_argument("--checkpoint", required=True, help="run folder (its last.pt) or .pt file")
    p.add_argument("--data", required=True, help="world store folder")
    p.add_argument("--splits", nargs="+", default=["val", "cf_midblock_brake"], help="splits to diagnose (default: val cf_midblock_brake)")
    p.add_argument("--limit", type=int, default=0, help="first N frames of each split (0 = all)")
    p.add_argument("--max-dist", type=float, default=2.0, help="m: centre distance within which a prediction matches a GT agent")
    p.add_argument("--out", default=None, help="JSON file for the summaries")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(handler=_cmd_agent_use)


def format_agent_use(name: str, summaries: dict) -> str:
    from causalvad.audit.compare import fmt_number

    cols = ("share_matched", "uniform_share", "entropy", "max_weight", "removed_m")
    lines = [f"agent use of {name} (mean [95 % scene-bootstrap interval]; removed_m over frames with a matched agent)",
             f"{'split':<22}{'frames':>7}{'matched':>9}" + "".join(f"{c:>26}" for c in cols)]
    for split, s in summaries.items():
        cells = "".join(f"{fmt_number(s[c]['value'])} [{fmt_number(s[c]['ci'][0])}, {fmt_number(s[c]['ci'][1])}]".rjust(26) for c in cols)
        lines.append(f"{split:<22}{s['frames']:>7}{s['mean_matched']:>9.2f}{cells}")
    return "\n".join(lines)


def _cmd_agent_use(args) -> int:
    import json

    from causalvad.atomic import atomic_write_text
    from causalvad.audit.agent_use import agent_use, summarize_agent_use
    from causalvad.data.store import open_store
    from pathlib import Path

    from causalvad.engine.inference import load_trained

    if args.max_dist <= 0:
        raise ValueError(f"--max-dist is {args.max_dist}; expected a distance > 0 (m)")
    checkpoint = Path(args.checkpoint)
    checkpoint = checkpoint / "last.pt" if checkpoint.is_dir() else checkpoint
    model, _, _ = load_trained(checkpoint, device=args.device)
    summaries = {}
    for split in args.splits:
        arrays = agent_use(model, open_store(args.data, split), limit=args.limit, max_dist_m=args.max_dist, progress=not args.quiet)
        summaries[split] = summarize_agent_use(arrays, seed=args.seed)
    print(format_agent_use(str(checkpoint), summaries))
    if args.out:
        atomic_write_text(args.out, json.dumps({"checkpoint": str(checkpoint), "splits": summaries}, indent=1))
        print(f"wrote {args.out}")
    return 0
