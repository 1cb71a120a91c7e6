"""`causalvad drive | drive-compare`: closed-loop driving in the world (or zero-shot in
highway-env with --sim) -> DRIVE.json, and planners compared on the same routes."""

from __future__ import annotations

import argparse
from pathlib import Path

from causalvad.cli.common import add_command, count, fit_named_baseline, non_negative, parse_planners
from causalvad.data.fingerprint import world_record
from causalvad.eval.verdicts import claim_verdicts, closed_loop_claims, verdict_lines
from causalvad.jsonfile import write_json
from causalvad.sim import compare
from causalvad.sim.compare import as_comparison, compare_drives, format_drive_comparison

DRIVE_DESCRIPTION = (
    "Drive a planner closed loop over a split's routes in the Causal Driving World (scenes drawn from the split's SCM, "
    "20-40 s each; plans tracked by pure pursuit + a speed loop on the world's kinematic bicycle at 10 Hz, re-planned "
    "at 2 Hz). Scores the Bench2Drive-style driving score, route completion and success rate (with infractions, their "
    "time and place, and per-ability success), and NAVSIM's PDMS with every sub-score on each route's key frames "
    "(4 s non-reactive rollouts from the logged state, the world's expert as reference). A run is driven with its "
    "final last.pt (a selected.pt only when named), never a checkpoint selected on val (a legacy best.pt). Writes DRIVE.json (the same command writes the same bytes)."
)


def register(sub) -> None:
    p = add_command(sub, "drive", _cmd_drive, torch=True, help="closed-loop driving: driving score / success rate and PDMS -> DRIVE.json",
                       description=DRIVE_DESCRIPTION)
    p.add_argument("--checkpoint", required=True,
                   help="run folder (its last.pt) or .pt file, or constant-velocity | ego-mlp | expert | always-brake")
    p.add_argument("--data", required=True, help="world store folder (its recorded world config; ego-mlp trains on its train split)")
    p.add_argument("--split", default=None, help="split whose SCM the routes are drawn from (val, train, or a cf_* suite) (default val; not with --sim)")
    p.add_argument("--routes", type=count(1), default=10, help="number of routes (route i is the same for every planner)")
    p.add_argument("--sim", default=None, metavar="highway:ENV",
                   help="drive zero-shot in highway-env instead of the world (ENV: intersection-v1, roundabout-v0, merge-v0, "
                        "highway-v0; needs the [highway] extra); --data still gives the raster's sensor model")
    p.add_argument("--episodes", type=count(1), default=None, help="with --sim: number of episodes (seeds --first-route ...; default --routes)")
    p.add_argument("--first-route", type=int, default=0, help="index of the first route")
    agents = p.add_mutually_exclusive_group()
    agents.add_argument("--reactive", dest="reactive", action="store_true", default=False,
                        help="the ego's lane group reacts to the simulated ego (the world's IDM)")
    agents.add_argument("--non-reactive", dest="reactive", action="store_false", help="agents replay their logs (default; NAVSIM's mode)")
    p.add_argument("--perturb", default=None, help="ego_velocity=FACTOR or ego_velocity=SPEEDmps on what the planner reads")
    p.add_argument("--replan-hz", type=float, default=2.0, help="re-planning rate (must divide the world's 10 Hz)")
    p.add_argument("--pdms-every", type=non_negative, default=2.0, help="seconds between the key frames PDMS scores (0: no PDMS)")
    p.add_argument("--duration", type=float, default=None, help="fixed route duration in s (default: drawn in 20..40)")
    p.add_argument("--inertia", type=count(0), default=0, metavar="N", help="also run the inertia test on N routes")
    p.add_argument("--video", type=count(0), default=0, metavar="K", help="write the first K rollouts as GIFs beside --out")
    p.add_argument("--seed", type=int, default=0, help="seed of the ego-mlp baseline")
    p.add_argument("--batch", type=int, default=8, metavar="N",
                   help="routes driven at once, the planner called once per step on all of them (does not change DRIVE.json)")
    p.add_argument("--workers", type=int, default=1, metavar="W",
                   help="processes the routes are sharded over (does not change DRIVE.json; one core each)")
    p.add_argument("--planner-batch", type=int, default=None, metavar="N",
                   help="live slots per planner forward (default 1: each observation alone, the serial path's bytes; "
                        "more pays where a forward is cheap per sample, e.g. a GPU); recorded in DRIVE.json")
    p.add_argument("--profile", default="bench2drive", choices=("bench2drive", "legacy"),
                   help="rules of DS / RC / SR (sim.profile; legacy: the rules before profiles); recorded in DRIVE.json")
    p.add_argument("--pdms-profile", default="navsim-v1", choices=("navsim-v1", "navsim-v1-box", "legacy"),
                   help="PDMS inputs (navsim-v1-box: NAVSIM's 5.18 x 2.30 m ego box); recorded in DRIVE.json")
    p.add_argument("--out", required=True, help="DRIVE.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = add_command(sub, "score-rollout", _cmd_score_rollout, torch=True,
                    help="score a rollout an outside planner drove in the registered env -> DRIVE.json (DS, PDMS, infractions)",
                    description="Replay a rollout file (the route indices, every plan passed to env.step, and the plans for "
                                "each route's PDMS key frames; sim/rollout.py, docs/external_planners.md) in the world of --data "
                                "and write the DRIVE.json `causalvad drive` would: `drive-compare` pairs it with any planner's "
                                "run on the same routes and settings.")
    p.add_argument("--data", required=True, help="world store folder (its recorded world config: the world the env drove)")
    p.add_argument("--rollout", required=True, help="rollout .npz written by the outside planner's loop")
    p.add_argument("--name", default="external", help="the planner's name in DRIVE.json (default external)")
    p.add_argument("--out", required=True, help="DRIVE.json")

    p = add_command(sub, "drive-compare", _cmd_drive_compare, help="compare planners' closed-loop runs on the same routes: intervals of the difference",
                       description=compare.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--planner", action="append", required=True, metavar="NAME=DRIVE.json[,DRIVE.json...]",
                   help="a planner and its DRIVE.json files, one per seed (repeatable)")
    p.add_argument("--reference", required=True, help="the planner every difference is taken against (e.g. VAD)")
    p.add_argument("--claims-of", default="CausalVAD",
                   help="the planner the paper's closed-loop claims (PDMS, DS, SR) are judged for, if among --planner; "
                        "with the ego velocity read as 0 by it and the reference, the zero-shot x0 PDMS claim instead")
    p.add_argument("--bootstrap", type=count(1), default=2000, help="bootstrap replicates")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--out", default=None, help="DRIVE_COMPARISON.json")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="compare runs driven on different worlds (default: refused; recorded in world_check)")


def _cmd_drive(args) -> int:
    from causalvad.eval.evaluate import parse_perturb  # heavy: torch, and the world's simulator (scipy, shapely)
    from causalvad.sim.drive import format_drive, run_drive, write_drive_json  # heavy: scipy, shapely
    from causalvad.sim.highway.drive import parse_sim  # heavy: scipy, shapely
    from causalvad.world.pairs_store import read_world_config  # heavy: scipy, shapely

    if not str(args.out).endswith(".json"):
        raise ValueError(f"--out {args.out}: expected a file name ending in .json")
    env_id = parse_sim(args.sim) if args.sim else None  # a bad environment is named before anything is read
    if env_id is not None and (args.split is not None or args.inertia > 0):
        given = " and ".join(flag for flag, on in (("--split", args.split is not None), ("--inertia", args.inertia > 0)) if on)
        raise ValueError(f"{given} drive the world's own routes; with --sim {args.sim} the episodes are highway-env's "
                         "(--episodes, --first-route): leave it out")
    split = args.split or "val"
    world = read_world_config(args.data)
    perturb = parse_perturb(args.perturb)
    fit_named_baseline(args.checkpoint, args.data, args.seed)
    video_dir = Path(args.out).parent / (Path(args.out).stem + "_videos") if args.video > 0 else None
    if env_id is not None:
        from causalvad.sim.highway.drive import format_highway, run_highway_drive  # optional: highway-env

        episodes = args.episodes if args.episodes is not None else args.routes
        result = run_highway_drive(world, env_id, args.checkpoint, data_dir=args.data, episodes=episodes,
                                   first_episode=args.first_route, perturb=perturb, replan_hz=args.replan_hz,
                                   video=args.video, video_dir=video_dir, progress=not args.quiet, seed=args.seed)
        summary, videos = [format_drive(result), format_highway(result)], min(args.video, episodes)
    else:
        result = run_drive(world, split, args.checkpoint, data_dir=args.data, routes=args.routes, reactive=args.reactive,
                           perturb=perturb, replan_hz=args.replan_hz, pdms_every_s=args.pdms_every,
                           first_route=args.first_route, video=args.video, video_dir=video_dir, progress=not args.quiet,
                           duration_s=args.duration, seed=args.seed, batch=args.batch, planner_batch=args.planner_batch,
                           workers=args.workers, profile=args.profile, pdms_profile=args.pdms_profile)
        if args.inertia > 0:
            from causalvad.sim.inertia import run_inertia  # heavy: as above

            result["inertia"] = run_inertia(world, args.checkpoint, data_dir=args.data, routes=args.inertia, perturb=perturb,
                                            reactive=args.reactive, seed=args.seed, batch=args.batch,
                                            planner_batch=args.planner_batch)
        summary, videos = [format_drive(result)], args.video
    result.update(world_record(args.data))  # the world store driven on, for drive-compare to check
    write_drive_json(args.out, result)
    print("\n".join(summary))
    print(f"wrote {args.out}" + (f" and {videos} video(s) in {video_dir}" if video_dir else ""))
    return 0


def _cmd_score_rollout(args) -> int:
    from causalvad.sim.drive import format_drive, write_drive_json  # heavy: scipy, shapely
    from causalvad.sim.rollout import load_rollout, score_rollout  # heavy: torch, scipy, shapely
    from causalvad.world.pairs_store import read_world_config  # heavy: scipy, shapely

    if not str(args.out).endswith(".json"):
        raise ValueError(f"--out {args.out}: expected a file name ending in .json")
    result = score_rollout(read_world_config(args.data), load_rollout(args.rollout), name=args.name)
    write_drive_json(args.out, result)
    print(format_drive(result))
    print(f"wrote {args.out}")
    return 0


def _cmd_drive_compare(args) -> int:
    planners = parse_planners(args.planner, kind="DRIVE", writer="causalvad drive --out")
    result = compare_drives(planners, reference=args.reference, n_boot=args.bootstrap, seed=args.seed,
                            allow_mismatch=args.allow_mismatch)
    print(format_drive_comparison(result))
    if args.claims_of in planners and args.claims_of != args.reference:
        judged = (args.claims_of, args.reference)
        claims = closed_loop_claims([p for name in judged for p in result["planners"][name]["perturb"]])
        if claims is None:
            print(f"\nno paper claim for {args.claims_of} against {args.reference} with these ego-velocity perturbations")
        else:
            result["verdicts"] = claim_verdicts(as_comparison(result), planner=args.claims_of, claims=claims)
            print("\n" + "\n".join(verdict_lines(result["verdicts"])))
    if args.out:
        write_json(args.out, result, indent=1)
        print(f"wrote {args.out}")
    return 0
