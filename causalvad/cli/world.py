"""`causalvad generate | world-stats | show | interventions`: the Causal Driving World's commands."""

from __future__ import annotations

from causalvad.cli.common import add_command, add_data_argument
from causalvad.config import apply_overrides
from causalvad.data.out_folder import check_out_folder
from causalvad.data.store import open_store
from causalvad.jsonfile import dumps
from causalvad.world.config import world_preset
from causalvad.world.generate import generate_world
from causalvad.world.stats import compare_world_stats, format_world_stats, format_world_stats_compare, world_stats

# The names of causalvad.world.interventions.INTERVENTIONS, here so that building the parser
# imports nothing heavy (tests/world/test_interventions.py checks that the two agree).
CAUSAL = ("jaywalker", "lead_braking", "cut_in", "crossing_traffic", "crosswalk_pedestrian")
SPURIOUS = ("crosswalk_paint", "empty_junction", "cones_off_route", "barriers_off_route", "parked_cars",
            "sidewalk_pedestrians", "weather")


def register(sub) -> None:
    p = add_command(sub, "generate", _cmd_generate, help="generate a Causal Driving World store")
    p.add_argument("--out", required=True, help="store folder (one sub-folder per split)")
    p.add_argument("--preset", default="nano", help="world size: smoke (seconds, for tests), nano (the embedded default), full")
    p.add_argument("--splits", nargs="+", default=None, help="splits to generate (default: all: train, val and the counterfactual suites)")
    p.add_argument("--seed", type=int, default=None, help="world seed (default: the preset's)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: OMP_NUM_THREADS when set, else the cores this process may use)")
    p.add_argument("overrides", nargs="*", help="world config as key=value (WorldConfig, world/config.py), e.g. ego_inertia=0.5 "
                                                "straight_bias=0; decorrelated=true for the oracle world; onset_share=0 for no "
                                                "onset scenes (world/onset.py, default 0.25)")

    p = add_command(sub, "world-stats", _cmd_world_stats, help="print the confounding statistics of each split of a store")
    add_data_argument(p, "store folder")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--compare", metavar="DATA_B", default=None,
                   help="a second store: print both side by side (columns A train, B train, A val, B val, ...)")

    p = add_command(sub, "show", _cmd_show, help="plot one sample: BEV (map, boxes, futures, ego plan) beside its cameras")
    add_data_argument(p, "store folder")
    p.add_argument("--split", default="val", help="split to read (default val)")
    p.add_argument("--index", type=int, default=0, help="sample index in the split (negative counts from the end)")
    p.add_argument("--out", required=True, help="PNG file")

    p = add_command(
        sub, "interventions", _cmd_interventions,
        help="paired interventions (factual, do(X=x)) from a world's SCM, for the causal audit",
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
    p.add_argument("--workers", type=int, default=None, help="processes (default: OMP_NUM_THREADS when set, else the cores this process may use)")
    p.add_argument("--seed", type=int, default=None, help="seed of the pairs' streams (default 0); the world's seed is mixed in")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help="interventions config as key=value, e.g. onset_lead_s=0.5 response_floor=1.0 "
                                                "key_frame=2 (fields of causalvad.world.pairs.PairsConfig)")


# The interventions' expert response is the MAX over the 6 future steps of the distance between the
# two arms' experts (world.pairs.expert_response, pairs.json 'expert_response_m'); the audit's
# responses are MEANS over the steps. The printed labels say which.
MAX_RESPONSE_LABEL = "max expert response over steps (m), mean over pairs"


def pairs_table(summary: dict) -> str:
    """The table `interventions` prints from pairs.json's summary: per intervention its kind, pairs
    kept, attempts, the expert's response (``MAX_RESPONSE_LABEL``) and the drops by reason."""
    head = MAX_RESPONSE_LABEL
    lines = [f"{'intervention':<22}{'kind':<10}{'pairs':>6}{'attempts':>10}  {head}  dropped"]
    for name, e in summary["interventions"].items():
        drops = ", ".join(f"{r} {n}" for r, n in e["dropped"].items()) or "-"
        lines.append(f"{name:<22}{e['kind']:<10}{e['pairs']:>6}{e['attempts']:>10}  "
                     f"{e['expert_response_m']['mean']:>{len(head)}.3f}  {drops}")
    return "\n".join(lines)


def _cmd_generate(args) -> int:
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed is {args.seed}; expected 0 or a positive integer")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers is {args.workers}; expected a positive integer")
    cfg = apply_overrides(world_preset(args.preset), args.overrides)
    if args.seed is not None:
        cfg = apply_overrides(cfg, [f"seed={args.seed}"])
    counts = generate_world(args.out, cfg, splits=args.splits, workers=args.workers)
    print(dumps(counts, indent=1))
    return 0


def _cmd_world_stats(args) -> int:
    data = args.resolve_data(args)
    if args.compare is not None:
        compared = compare_world_stats(data, args.compare)
        print(dumps(compared, indent=1) if args.json else format_world_stats_compare(compared))
        return 0
    stats = world_stats(data)
    print(dumps(stats, indent=1) if args.json else format_world_stats(stats))
    return 0


def _cmd_show(args) -> int:
    from causalvad.viz.sample_plot import plot_sample  # heavy: matplotlib

    data = args.resolve_data(args)
    store = open_store(data, args.split)
    if not -len(store) <= args.index < len(store):
        raise ValueError(f"--index {args.index} is out of range: split {args.split!r} of {data} has {len(store)} "
                         f"samples (indices 0..{len(store) - 1})")
    plot_sample(store[args.index], args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_interventions(args) -> int:
    from causalvad.world.pairs import check_interventions, pairs_preset  # heavy: the world's simulator (scipy, shapely)
    from causalvad.world.pairs_store import generate_pairs  # heavy: scipy, shapely

    for flag, value in (("--pairs", args.pairs), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise ValueError(f"{flag} is {value}; expected a positive integer")
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed is {args.seed}; expected 0 or a positive integer")
    check_out_folder(args.out, "interventions", "a pairs folder", own="pairs folder")  # before anything is made
    names = None
    if args.interventions is not None:
        names = [n.strip() for n in args.interventions.split(",") if n.strip()]
        if not names:
            raise ValueError(f"--interventions {args.interventions!r} names none; expected names such as jaywalker,weather")
    names = check_interventions(names)
    pcfg = apply_overrides(pairs_preset(args.preset), args.overrides)
    extra = ([f"pairs={args.pairs}"] if args.pairs is not None else []) + ([f"seed={args.seed}"] if args.seed is not None else [])
    pcfg = apply_overrides(pcfg, extra)
    summary = generate_pairs(args.data, args.out, pcfg, names, workers=args.workers, progress=not args.quiet)
    print(pairs_table(summary))
    print(f"wrote {args.out}/pairs.json")
    return 0
