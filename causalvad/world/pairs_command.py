"""Argument parsing for `causalvad interventions` (the paired-interventions generator)."""

from __future__ import annotations

# The names of causalvad.world.interventions.INTERVENTIONS, here so that building the parser
# imports nothing heavy (tests/test_interventions.py checks that the two agree).
CAUSAL = ("jaywalker", "lead_braking", "cut_in", "crossing_traffic", "crosswalk_pedestrian")
SPURIOUS = ("crosswalk_paint", "empty_junction", "cones_off_route", "barriers_off_route", "parked_cars",
            "sidewalk_pedestrians", "weather")


def add_interventions_command(sub) -> None:
    p = sub.add_parser(
        "interventions", help="paired interventions (factual, do(X=x)) from a world's SCM, for the causal audit",
        description="Draw base scenes from the world's SCM (the config in WORLD/train/manifest.json), apply one intervention "
                    "each with its own random stream, replay the factual ego's past in the intervened arm and let the expert "
                    "drive from the key frame. Writes one store split per intervention (PAIRS/NAME: pairs of samples, factual "
                    "then intervened, tokens NAME-00000-factual / NAME-00000-intervened) and PAIRS/pairs.json (kinds, kept "
                    "pairs, attempts, drops by reason, expert responses). Causal interventions: "
                    + ", ".join(CAUSAL) + "; spurious: " + ", ".join(SPURIOUS) + ". Resumes: finished shards are kept.",
    )
    p.add_argument("--data", required=True, metavar="WORLD", help="a Causal Driving World store (read only: its train manifest's config)")
    p.add_argument("--out", required=True, metavar="PAIRS", help="output folder (one store split per intervention, pairs.json)")
    p.add_argument("--pairs", type=int, default=None, metavar="N", help="pairs kept per intervention (default: the preset's: smoke 4, nano 200)")
    p.add_argument("--preset", choices=("smoke", "nano"), default="nano", help="smoke: 4 pairs each (tests); nano: 200 each (default)")
    p.add_argument("--interventions", default=None, metavar="NAMES", help="only these, comma-separated, e.g. jaywalker,weather (default: all)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: 2, or 1 on a single core)")
    p.add_argument("--seed", type=int, default=None, help="seed of the pairs' streams (default 0); the world's seed is mixed in")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help="interventions config as key=value, e.g. onset_lead_s=0.5 response_floor=1.0 "
                                                "key_frame=2 (fields of causalvad.world.pairs.PairsConfig)")
    p.set_defaults(handler=_cmd_interventions)


def _cmd_interventions(args) -> int:
    from causalvad.config import apply_overrides
    from causalvad.world.pairs import check_interventions, pairs_preset
    from causalvad.world.pairs_store import format_pairs_table, generate_pairs

    for flag, value in (("--pairs", args.pairs), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise ValueError(f"{flag} is {value}; expected a positive integer")
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed is {args.seed}; expected 0 or a positive integer")
    names = check_interventions([n.strip() for n in args.interventions.split(",") if n.strip()] if args.interventions else None)
    pcfg = apply_overrides(pairs_preset(args.preset), args.overrides)
    extra = ([f"pairs={args.pairs}"] if args.pairs is not None else []) + ([f"seed={args.seed}"] if args.seed is not None else [])
    pcfg = apply_overrides(pcfg, extra)
    summary = generate_pairs(args.data, args.out, pcfg, names, workers=args.workers, progress=not args.quiet)
    print(format_pairs_table(summary))
    print(f"wrote {args.out}/pairs.json")
    return 0
