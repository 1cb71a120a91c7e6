"""What onset scenes cost the world's generation: one train shard timed per ``onset_share``, in one run.

    .venv/bin/python benchmarks/world_generation.py --preset nano --shares 0 0.25 0.5 [--shard 0] [--repeats 1]

Each share generates the same shard (``generate_shard``: simulation, frames, sensors; no disk
writes) in this process, one after the other, so the shares are compared within one sitting.
Prints one JSON line per share: seconds (the best of ``--repeats``), samples, scenes and onset
scenes. Run it with ``OMP_NUM_THREADS=1`` (a world worker is one process on one core).
"""

from __future__ import annotations

import argparse
import json
import time

from causalvad.config import apply_overrides
from causalvad.world.config import world_preset
from causalvad.world.generate import generate_shard


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="nano", help="world preset (its samples_per_shard is the shard size)")
    parser.add_argument("--shares", type=float, nargs="+", default=[0.0, 0.25, 0.5], help="onset_share values to time")
    parser.add_argument("--shard", type=int, default=0, help="which train shard")
    parser.add_argument("--repeats", type=int, default=1, help="timings per share; the best is reported")
    args = parser.parse_args()
    for share in args.shares:
        cfg = apply_overrides(world_preset(args.preset), [f"onset_share={share}"])
        best, samples = float("inf"), []
        for _ in range(max(1, args.repeats)):
            start = time.perf_counter()
            samples = generate_shard(cfg, "train", args.shard, cfg.samples_per_shard)
            best = min(best, time.perf_counter() - start)
        scenes = {s.scene for s in samples}
        onsets = {s.scene for s in samples if "onset" in s.context}
        print(json.dumps({"onset_share": share, "seconds": round(best, 2), "samples": len(samples),
                          "scenes": len(scenes), "onset_scenes": len(onsets)}), flush=True)


if __name__ == "__main__":
    main()
