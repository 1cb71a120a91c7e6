r"""`causalvad audit-compare`: several planners' audits (one per seed) against a reference.

    causalvad audit-compare --reference VAD --control Oracle \
        --planner VAD=a/VAD-s0.json,a/VAD-s1.json,a/VAD-s2.json \
        --planner Oracle=a/Oracle-s0.json,a/Oracle-s1.json,a/Oracle-s2.json \
        --planner CausalVAD=a/CausalVAD-s0.json,... --out COMPARISON.json --figure COMPARISON.png

Prints each metric's mean ± std over seeds with the 95 % hierarchical paired-bootstrap interval
of (planner − reference), whether the testbed bites (``--control``, the oracle) and the verdict
on each paper claim for ``--claims-of`` (default CausalVAD, when given); see ``eval/verdicts.py``.
"""

from __future__ import annotations

import json
from pathlib import Path


def add_compare_command(sub) -> None:
    p = sub.add_parser("audit-compare", help="compare planners' audits across seeds: intervals of the difference, testbed check, verdicts",
                       description=__doc__.split("\n\n", 1)[1], formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--planner", action="append", required=True, metavar="NAME=AUDIT.json[,AUDIT.json...]",
                   help="a planner and its audits, one per seed (repeatable)")
    p.add_argument("--reference", required=True, help="the planner every difference is taken against (e.g. VAD)")
    p.add_argument("--control", default=None, help="the positive control whose gap to the reference decides whether the testbed bites")
    p.add_argument("--claims-of", default="CausalVAD", help="the planner the paper's claims are judged for (if among --planner)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replicates")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--out", default=None, help="COMPARISON.json")
    p.add_argument("--figure", default=None, help="COMPARISON.png (bars per cause with intervals)")
    p.set_defaults(handler=_cmd_compare)


def parse_planners(items: list[str], kind: str = "AUDIT", writer: str = "causalvad audit --out") -> dict[str, list[Path]]:
    """['NAME=a.json,b.json', ...] -> {NAME: [a.json, b.json]}; every file must exist
    (``kind`` and ``writer`` name the files and the command that writes them in errors)."""
    planners: dict[str, list[Path]] = {}
    for item in items:
        name, sep, files = item.partition("=")
        if not sep or not name.strip() or not files.strip():
            raise ValueError(f"--planner {item!r}: expected NAME={kind}.json[,{kind}.json...]")
        if name in planners:
            raise ValueError(f"--planner {name!r} is given twice")
        paths = [Path(f.strip()) for f in files.split(",") if f.strip()]
        for path in paths:
            if not path.is_file():
                raise FileNotFoundError(f"--planner {name}: {kind} file {path} does not exist (write it with `{writer}`)")
        planners[name.strip()] = paths
    return planners


def _cmd_compare(args) -> int:
    from causalvad.atomic import atomic_write_text
    from causalvad.audit.compare import compare_audits, format_comparison
    from causalvad.eval.verdicts import claim_verdicts, testbed_bites, verdict_lines

    planners = parse_planners(args.planner)
    if args.reference not in planners:
        raise ValueError(f"--reference {args.reference!r} is not among the planners ({', '.join(planners)})")
    if args.control is not None and args.control not in planners:
        raise ValueError(f"--control {args.control!r} is not among the planners ({', '.join(planners)})")
    comparison = compare_audits(planners, reference=args.reference, n_boot=args.bootstrap, seed=args.seed)
    result = {"comparison": comparison}
    print(format_comparison(comparison))
    if args.control is not None:
        testbed = testbed_bites(comparison, control=args.control)
        result["testbed"] = testbed
        won, of = testbed["better"], testbed["of"]
        print(f"\ntestbed: {args.control} better than {args.reference} on {won['suites']}/{of['suites']} suites, "
              f"{won['causal']}/{of['causal']} causes, {won['spurious']}/{of['spurious']} spurious interventions "
              f"({testbed['seeds']} seeds): {'bites' if testbed['bites'] else 'does not bite'}"
              + ("" if testbed["judged"] else " (not judged: fewer than 3 seeds)"))
    if args.claims_of in planners:
        result["verdicts"] = claim_verdicts(comparison, planner=args.claims_of)
        print("\n" + "\n".join(verdict_lines(result["verdicts"])))
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    if args.figure:
        from causalvad.audit.figure import audit_figure

        print(f"wrote {audit_figure(comparison, args.figure)}")
    return 0
