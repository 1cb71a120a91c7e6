"""Closed-loop speed: simulated seconds per wall second, the serial path and the batched paths side by side.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/closed_loop.py --world WORLD --run RUN [--routes 8]

Per planner (the run's final checkpoint, and the expert), each mode drives the same ``val``
routes 0..N-1 of WORLD (non-reactive, 2 Hz re-planning, PDMS every 2 s):

  serial           the route-by-route loop: ``drive.drive_route`` + ``pdms_frames.score_route_frames``
                   (one planner call per observation, as before ``sim.vector``)
  batched          ``run_drive(batch=B, planner_batch=P)``: B routes in flight, one ``plan_batch``
                   call per step on all their observations and the new routes' PDMS frames
  batched-pP       the same with the planner's forward on P live slots + 1 dummy (``--planner-batch``)
  workers-W        ``run_drive(workers=W)``: routes sharded over W processes (one core each)

Simulated seconds: the closed-loop time driven (hand-over to the route's end, summed over
routes); wall: the whole call (planner loading, route drawing, PDMS frames included), the best
of ``--repeats`` rounds that run the modes in turn (the machine's other load drifts). Each
batched mode also says whether its routes' records are byte-identical to the serial ones
(they must be for planner_batch 1 and for the expert at any planner_batch).

Then the run's forward alone, per sample, at batch 1 and at P+1 (the fixed shape of
``planner_batch=P``): whether batching pays on this machine at all.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def serial_drive(world, spec, data_dir, routes: int) -> list[dict]:
    from causalvad.sim.drive import round_floats, drive_route
    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.pdms import aggregate_pdms
    from causalvad.sim.pdms_frames import score_route_frames
    from causalvad.sim.planners import make_planner
    from causalvad.sim.routes import draw_route

    env = DrivingEnv(world, "val")
    planner, _ = make_planner(spec, data_dir, env)
    records = []
    for i in range(routes):
        route = draw_route(world, "val", i)
        rec = drive_route(env, planner, route)
        rec["pdms"] = aggregate_pdms(score_route_frames(route, planner, world, road=env.road))
        records.append(rec)
    return round_floats(records)


def main(argv=None) -> int:
    import torch

    from causalvad.sim.drive import run_drive
    from causalvad.world.pairs_store import read_world_config

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", required=True, help="world store (its recorded config)")
    ap.add_argument("--run", required=True, help="trained run folder (its last.pt)")
    ap.add_argument("--routes", type=int, default=8)
    ap.add_argument("--batch", type=int, default=8, help="routes in flight in the batched modes")
    ap.add_argument("--planner-batch", type=int, default=8, help="P of the batched-pP mode")
    ap.add_argument("--workers", type=int, default=2, help="W of the workers-W mode (0: skip it)")
    ap.add_argument("--planners", default="run,expert", help="comma list among run, expert, constant-velocity")
    ap.add_argument("--repeats", type=int, default=2, help="rounds over the modes; the best wall time is reported")
    args = ap.parse_args(argv)
    world = read_world_config(args.world)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} "
          f"torch thread(s), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, load average {os.getloadavg()[0]:.2f}")
    print(f"{args.routes} val routes of {args.world}")
    print("| planner | mode | wall (s) | simulated (s) | sim s / wall s | records = serial |")
    print("|---|---|---|---|---|---|")
    for which in args.planners.split(","):
        spec = args.run if which == "run" else which
        modes = [("serial", None), (f"batched (B={args.batch}, P=1)", dict(batch=args.batch, planner_batch=1)),
                 (f"batched (B={args.batch}, P={args.planner_batch})", dict(batch=args.batch, planner_batch=args.planner_batch))]
        if args.workers > 1:
            modes.append((f"workers-{args.workers} (B={args.batch}, P=1)", dict(batch=args.batch, planner_batch=1, workers=args.workers)))
        walls: dict[str, list[float]] = {label: [] for label, _ in modes}
        outputs: dict[str, str] = {}
        for _ in range(args.repeats):
            for label, kwargs in modes:
                start = time.perf_counter()
                if kwargs is None:
                    records = serial_drive(world, spec, args.world, args.routes)
                else:
                    records = run_drive(world, "val", spec, data_dir=args.world, routes=args.routes, **kwargs)["routes"]
                walls[label].append(time.perf_counter() - start)
                outputs[label] = json.dumps(records, sort_keys=True)
                simulated = sum(r["end_time_s"] - 2.0 for r in records)
        for label, _ in modes:
            wall = min(walls[label])
            same = "–" if label == "serial" else str(outputs[label] == outputs["serial"])
            print(f"| {which} | {label} | {wall:.1f} (of {', '.join(f'{w:.1f}' for w in walls[label])}) | {simulated:.1f} | "
                  f"{simulated / wall:.1f} | {same} |", flush=True)
    forward_per_sample(world, args.run, args.world, args.planner_batch)
    return 0


def forward_per_sample(world, run, data_dir, size: int, repeats: int = 20) -> None:
    """Median ms per live sample of the run's forward at batch 1 and at ``size`` live + 1 dummy."""
    import numpy as np
    import torch

    from causalvad.sim.env import DrivingEnv
    from causalvad.sim.planners import Query, make_planner
    from causalvad.sim.routes import draw_route

    env = DrivingEnv(world, "val")
    queries = []
    for i in range(size):
        env.reset(options={"route_object": draw_route(world, "val", i)})
        queries.append(Query(env.sample))
    planner, _ = make_planner(run, data_dir, env)
    for n in (1, size):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            planner.plan_batch(queries[:n], n)
            times.append(time.perf_counter() - start)
        shape = n if n == 1 else n + 1
        print(f"forward of {shape} sample(s) ({n} live): median {np.median(times) * 1e3:.1f} ms, "
              f"{np.median(times) / n * 1e3:.2f} ms per live sample ({torch.get_num_threads()} thread(s))")


if __name__ == "__main__":
    raise SystemExit(main())
