"""`causalvad audit | agent-use | audit-compare`: the causal audit of one planner, its agent use,
and several planners' audits compared across seeds."""

from __future__ import annotations

import argparse
from pathlib import Path

from causalvad.audit.compare import compare_audits, format_comparison
from causalvad.audit.format import format_agent_use, format_audit, format_mediation, format_probe
from causalvad.audit.gap_share import family_gap_shares, gap_share_lines
from causalvad.audit.mediation import site_mediation, summarize_mediation
from causalvad.audit.run import AuditConfig, run_audit, save_audit
from causalvad.cli.common import add_command, count, fit_named_baseline, parse_planners
from causalvad.data.arms_apart import open_pair_split
from causalvad.data.fingerprint import world_record
from causalvad.data.store import open_store
from causalvad.eval.family_bite import family_bite, family_bite_lines
from causalvad.eval.verdicts import bite_verdict, claim_verdicts, testbed_bites, verdict_lines
from causalvad.jsonfile import write_json

AUDIT_DESCRIPTION = (
    "The causal audit of one planner: brake recall / false-brake rate / balanced event score / key-frame L2 on val "
    "and every counterfactual suite, response error and ratio per causal intervention and sensitivity per spurious "
    "one (with --pairs), and reliance on the agent / map queries (through the model's planning sites) and on the "
    "ego velocity, each with its frame count and a bootstrap interval. A run is scored by its final last.pt, "
    "never a checkpoint selected on val (a legacy best.pt). Writes AUDIT.json and AUDIT.npz (the per-frame / per-pair arrays that "
    "causalvad.audit.compare.compare_audits needs to compare planners across seeds). With --predictions DIR instead "
    "of --checkpoint, any planner is audited from its predictions files (docs/external_planners.md): events and pairs "
    "as above, reliance and mediation reported as not available (they perturb the planner itself)."
)


AGENT_USE_DESCRIPTION = (
    "The agent-use diagnosis of one trained run, per split: the ego-agent attention's share on the object queries "
    "matched to ground-truth agents (beside the share uniform attention would give, its entropy and largest weight), "
    "and how far the plan moves (m) when those matched agents' queries are zeroed at the agents_before_planning "
    "site. Means with 95 % scene-bootstrap intervals. A planner that reads the agents puts more than the uniform "
    "share on them and moves when they are removed. With --probe-frames, ridge probes fit on train say whether the "
    "agent queries entering planning hold the agents' position, speed and braking at all (R^2 on each split). "
    "Scores the run's final last.pt."
)

COMPARE_DESCRIPTION = r"""    causalvad audit-compare --reference VAD --control Oracle \
        --planner VAD=a/VAD-s0.json,a/VAD-s1.json,a/VAD-s2.json \
        --planner Oracle=a/Oracle-s0.json,a/Oracle-s1.json,a/Oracle-s2.json \
        --planner CausalVAD=a/CausalVAD-s0.json,... --out COMPARISON.json --figure COMPARISON.png

Prints each metric's mean ± std over seeds with the 95 % hierarchical paired-bootstrap interval
of (planner − reference), whether the testbed bites (``--control``, the oracle) and the verdict
on each paper claim for ``--claims-of`` (default CausalVAD, when given); see ``eval/verdicts.py``.
"""


def register(sub) -> None:
    p = add_command(sub, "audit", _cmd_audit, torch=True, help="the causal audit: event metrics, paired interventions, reliance, with intervals",
                       description=AUDIT_DESCRIPTION)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="run folder (its last.pt) or .pt file, or constant-velocity | ego-mlp | expert")
    src.add_argument("--predictions", metavar="DIR",
                     help="any planner by its predictions files: DIR/SPLIT.npz per audited split and DIR/pairs/NAME.npz per "
                          "intervention (token + plan, as `causalvad predict` writes; docs/external_planners.md); "
                          "reliance and mediation are then reported as not available")
    p.add_argument("--data", required=True, help="world store folder (val and the cf_* suites)")
    p.add_argument("--pairs", default=None, help="paired-intervention folder (pairs.json + one split per intervention)")
    p.add_argument("--splits", nargs="+", default=None, help="splits for the event metrics (default: val and every cf_* suite there)")
    p.add_argument("--by", action="append", default=[], metavar="KEY",
                   help="also split the event metrics by KEY (command, or any context key: intersection, road_type, ...); repeatable")
    p.add_argument("--limit", type=count(0), default=0, help="first N frames of each split and first N pairs of each intervention (0 = all)")
    p.add_argument("--out", required=True, help="AUDIT.json (its arrays go to the sibling AUDIT.npz)")
    p.add_argument("--figure", default=None, help="AUDIT.png: response error, sensitivity and event score with intervals")
    p.add_argument("--bootstrap", type=count(1), default=2000, help="bootstrap replicates per interval")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap, the scene derangement and the ego-mlp baseline")
    p.add_argument("--decel-threshold", type=float, default=1.0, help="m/s: speed drop that counts as braking (the world's)")
    p.add_argument("--accel-eps", type=float, default=0.5, help="m/s^2: smaller accelerations do not count for key frames")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = add_command(sub, "agent-use", _cmd_agent_use, torch=True, help="does the planner attend to (and use) the true agents? attention share and removal",
                       description=AGENT_USE_DESCRIPTION)
    p.add_argument("--checkpoint", required=True, help="run folder (its last.pt) or .pt file")
    p.add_argument("--data", required=True, help="world store folder")
    p.add_argument("--splits", nargs="+", default=["val", "cf_midblock_brake"], help="splits to diagnose (default: val cf_midblock_brake)")
    p.add_argument("--limit", type=count(0), default=0, help="first N frames of each split (0 = all)")
    p.add_argument("--pairs", default=None, help="paired-intervention folder (causalvad interventions): add the site mediation of each")
    p.add_argument("--interventions", nargs="+", default=None, help="with --pairs: these interventions only (default: all)")
    p.add_argument("--probe-frames", type=count(0), default=0,
                   help="also probe what the agent queries entering planning hold (agent_probe.py): ridge regressions "
                        "fit on the first N train frames, R^2 on each split (0 = no probe; 2000 is plenty)")
    p.add_argument("--max-dist", type=float, default=2.0, help="m: centre distance within which a prediction matches a GT agent")
    p.add_argument("--out", default=None, help="JSON file for the summaries")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = add_command(sub, "audit-compare", _cmd_compare, help="compare planners' audits across seeds: intervals of the difference, testbed check, verdicts",
                       description=COMPARE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--planner", action="append", required=True, metavar="NAME=AUDIT.json[,AUDIT.json...]",
                   help="a planner and its audits, one per seed (repeatable)")
    p.add_argument("--reference", required=True, help="the planner every difference is taken against (e.g. VAD)")
    p.add_argument("--control", default=None, help="the positive control whose gap to the reference decides whether the testbed bites")
    p.add_argument("--claims-of", default="CausalVAD", help="the planner the paper's claims are judged for (if among --planner)")
    p.add_argument("--interventional", default=None, metavar="NAME",
                   help="the interventional control (train.pairs): judge the family's bite with the right control per item "
                        "(eval/family_bite.py: causes and agent-borne suites against NAME, spurious and map-borne against "
                        "--control, both against --reference as the plain planner)")
    p.add_argument("--gap-of", action="append", default=[], metavar="NAME",
                   help="with --interventional: the share of each item's plain -> control gap that NAME closes, with its "
                        "interval (repeatable; default: --claims-of when given)")
    p.add_argument("--bootstrap", type=count(1), default=2000, help="bootstrap replicates")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--out", default=None, help="COMPARISON.json")
    p.add_argument("--figure", default=None, help="COMPARISON.png (bars per cause with intervals)")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="compare audits made on different worlds or pairs sets (default: refused; recorded in checks)")


def _display_name(spec: str) -> str:
    """A baseline's name, or the run folder's name (RUN for RUN/ and RUN/last.pt)."""
    path = Path(spec)
    return path.parent.name if path.suffix == ".pt" else (path.name or spec)


def _cmd_audit(args) -> int:
    from causalvad.audit.figure import audit_figure  # heavy: matplotlib

    if args.figure is not None and not str(args.figure).lower().endswith(".png"):
        raise ValueError(f"--figure {args.figure}: expected a file name ending in .png")
    if Path(args.out).is_dir():  # named before the audit runs, so no AUDIT.npz is left beside a folder
        raise ValueError(f"--out {args.out} is a folder; expected a file name such as {Path(args.out) / 'AUDIT.json'}")
    if args.checkpoint is not None:
        fit_named_baseline(args.checkpoint, args.data, args.seed)
    cfg = AuditConfig(decel_threshold=args.decel_threshold, accel_eps=args.accel_eps, bootstrap=args.bootstrap, seed=args.seed)
    audit = run_audit(args.checkpoint, args.data, pairs_dir=args.pairs, splits=args.splits, by=tuple(args.by),
                      limit=args.limit, cfg=cfg, device=args.device, progress=not args.quiet, predictions=args.predictions)
    npz = save_audit(args.out, audit)
    print(format_audit(audit.summary))
    print(f"wrote {args.out} and {npz}")
    if args.figure:
        name = _display_name(args.checkpoint if args.checkpoint is not None else args.predictions)
        comparison = compare_audits({name: [audit]}, reference=name, n_boot=args.bootstrap, seed=args.seed)
        print(f"wrote {audit_figure(comparison, args.figure)}")
    return 0


def _intervention_kinds(pairs_dir, names) -> dict:
    """{intervention: kind} of ``names`` (None: every intervention of ``pairs_dir``), checked before any work."""
    from causalvad.world.pairs_store import list_interventions  # heavy: the world's simulator (scipy, shapely)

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
    summaries = {}
    for name in kinds:
        arrays = site_mediation(model, open_pair_split(pairs_dir, name), str(Path(pairs_dir) / name), progress=progress)
        summaries[name] = summarize_mediation(arrays, seed=seed)
    return summaries


def _cmd_agent_use(args) -> int:
    from causalvad.audit.agent_use import agent_use, summarize_agent_use  # heavy: torch
    from causalvad.engine.inference import load_trained  # heavy: torch
    from causalvad.eval.planners import PLANNER_NAMES  # heavy: torch

    if args.max_dist <= 0:
        raise ValueError(f"--max-dist is {args.max_dist}; expected a distance > 0 (m)")
    if args.checkpoint in PLANNER_NAMES:
        raise ValueError(f"--checkpoint {args.checkpoint} is a baseline: it has no planning sites or attention to "
                         "diagnose; agent-use reads a trained run (a run folder or .pt file)")
    kinds = _intervention_kinds(args.pairs, args.interventions)
    world = world_record(args.data)
    if args.pairs is not None:
        from causalvad.world.pairs_world import check_pairs_world  # heavy: the world's simulator (scipy, shapely)

        world["pairs_check"] = check_pairs_world(args.pairs, args.data)  # before any work: the pairs come from --data
    checkpoint = Path(args.checkpoint)
    checkpoint = checkpoint / "last.pt" if checkpoint.is_dir() else checkpoint
    model, _, _ = load_trained(checkpoint, device=args.device)
    summaries = {}
    for split in args.splits:
        arrays = agent_use(model, open_store(args.data, split), limit=args.limit, max_dist_m=args.max_dist, progress=not args.quiet)
        summaries[split] = summarize_agent_use(arrays, seed=args.seed)
    print(format_agent_use(str(checkpoint), summaries))
    result = {"checkpoint": str(checkpoint), **world, "splits": summaries}
    if args.probe_frames:
        from causalvad.audit.agent_probe import agent_probe  # heavy: torch

        scored = {split: open_store(args.data, split) for split in args.splits}
        result["probe"] = agent_probe(model, open_store(args.data, "train"), scored, fit_limit=args.probe_frames,
                                      limit=args.limit, max_dist_m=args.max_dist, progress=not args.quiet)
        print(format_probe(str(checkpoint), result["probe"]))
    if kinds:
        result["mediation"] = _mediation(model, args.pairs, kinds, args.seed, not args.quiet)
        result["intervention_kinds"] = kinds
        print(format_mediation(str(checkpoint), result["mediation"], kinds))
    if args.out:
        write_json(args.out, result, indent=1)
        print(f"wrote {args.out}")
    return 0


def _cmd_compare(args) -> int:
    planners = parse_planners(args.planner)
    if args.reference not in planners:
        raise ValueError(f"--reference {args.reference!r} is not among the planners ({', '.join(planners)})")
    for option, name in (("--control", args.control), ("--interventional", args.interventional), *(("--gap-of", g) for g in args.gap_of)):
        if name is not None and name not in planners:
            raise ValueError(f"{option} {name!r} is not among the planners ({', '.join(planners)})")
    if (args.interventional or args.gap_of) and args.control is None:
        raise ValueError("--interventional and --gap-of need --control (the exposure-preserving oracle of the same family)")
    if args.gap_of and args.interventional is None:
        raise ValueError("--gap-of needs --interventional: a gap is plain -> the control that judges each item")
    comparison = compare_audits(planners, reference=args.reference, n_boot=args.bootstrap, seed=args.seed,
                                allow_mismatch=args.allow_mismatch)
    result = {"comparison": comparison}
    print(format_comparison(comparison))
    if args.control is not None:
        testbed = testbed_bites(comparison, control=args.control)
        result["testbed"] = testbed
        won, of = testbed["better"], testbed["of"]
        print(f"\ntestbed: {args.control} better than {args.reference} on {won['suites']}/{of['suites']} suites, "
              f"{won['causal']}/{of['causal']} causes, {won['spurious']}/{of['spurious']} spurious interventions "
              f"({testbed['seeds']} seeds): {bite_verdict(testbed)}")
    if args.interventional is not None:
        bite = family_bite(comparison, interventional=args.interventional, oracle=args.control)
        candidates = args.gap_of or ([args.claims_of] if args.claims_of in planners else [])
        result["family_bite"] = bite
        result["gap_shares"] = family_gap_shares(planners, bite, candidates, n_boot=args.bootstrap, seed=args.seed)
        print("\n" + "\n".join(family_bite_lines(bite)))
        if candidates:
            print("\n" + "\n".join(gap_share_lines(result["gap_shares"])))
    if args.claims_of in planners:
        result["verdicts"] = claim_verdicts(comparison, planner=args.claims_of)
        print("\n" + "\n".join(verdict_lines(result["verdicts"])))
    if args.out:
        write_json(args.out, result, indent=1)
        print(f"wrote {args.out}")
    if args.figure:
        from causalvad.audit.figure import audit_figure  # heavy: matplotlib

        print(f"wrote {audit_figure(comparison, args.figure)}")
    return 0
