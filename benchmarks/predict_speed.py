"""Time `predict` over a store split for a freshly built planner (weights do not change the cost),
one source tree per call (run it with PYTHONPATH=TREE, from outside the tree, to compare versions).

    PYTHONPATH=TREE .venv/bin/python benchmarks/predict_speed.py --data worlds/nano --preset nano --limit 400 [key=value ...]

Prints frames/s of ``engine.inference.predict`` at its default batch size (a temporal model, e.g.
``model.raster_temporal=true`` or a sparse preset, gets the previous frame's BEV within a scene).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch


def main(argv=None) -> dict:
    from causalvad.engine.run_config import run_preset
    from causalvad.data.store import open_store
    from causalvad.engine.build import build_model
    from causalvad.engine.inference import predict

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--preset", default="nano")
    p.add_argument("--limit", type=int, default=400)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model(run_preset(args.preset, args.overrides)).eval()
    store = open_store(args.data, args.split)
    predict(model, store, limit=16, progress=False)  # warm-up: allocator, shard cache
    started = time.perf_counter()
    out = predict(model, store, limit=args.limit, progress=False)
    seconds = time.perf_counter() - started
    result = {"package": os.path.dirname(__import__("causalvad").__file__), "preset": args.preset, "overrides": args.overrides,
              "temporal": bool(getattr(model, "temporal", False)), "frames": len(out["plan"]), "threads": args.threads,
              "seconds": round(seconds, 2), "frames_per_s": round(len(out["plan"]) / seconds, 1),
              "load_avg_1min": round(os.getloadavg()[0], 2)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
