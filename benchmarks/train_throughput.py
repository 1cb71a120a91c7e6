"""Training throughput as `causalvad train` sees it: samples/s of a short run, for one or more
source trees side by side (a checkout of an older commit beside this one), one at a time.

    .venv/bin/python benchmarks/train_throughput.py --data worlds/nano --trees /tmp/old . \
        --steps 150 --layout 1x2 --layout 2x1 [key=value ...]

``--layout PxT``: P processes with T threads each; P > 1 runs torchrun (gloo DDP) with
``train.batch_size`` per process, so its global batch is P times larger; with ``--independent``
P separate trainings (seeds 0..P-1) instead, started together as `reproduce --jobs` runs them,
their samples/s summed. The number is the
training loop's own (log.jsonl's last ``samples_per_s``: samples over wall time since the first
step, the val pass excluded), and ``steady_samples_per_s`` the rate over the last two thirds of
the steps (without the start-up: shard decoding, the first step). Runs go to a temporary folder
and are deleted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def run_once(tree: Path, data: str, preset: str, steps: int, processes: int, threads: int, overrides: list[str],
             independent: bool = False) -> dict:
    """One layout's samples/s. ``independent``: the P processes are P separate trainings (seeds
    0..P-1) started together, as `reproduce --jobs` runs them; their rates are summed."""
    with tempfile.TemporaryDirectory(prefix="throughput-") as tmp:
        outs = [Path(tmp) / f"run{i}" for i in range(processes if independent else 1)]

        def command(out: Path, seed: int) -> list[str]:
            args = ["train", "--data", data, "--out", str(out), "--preset", preset, "--threads", str(threads), "--quiet",
                    f"train.max_steps={steps}", "train.max_val_samples=8", *overrides, *([f"train.seed={seed}"] if independent else [])]
            if processes > 1 and not independent:
                return [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}", "-m", "causalvad", *args]
            return [sys.executable, "-m", "causalvad", *args]

        env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": str(threads)}
        # cwd outside every tree: ``python -m`` puts the working directory ahead of PYTHONPATH
        started = [subprocess.Popen(command(out, i), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp)
                   for i, out in enumerate(outs)]
        for proc in started:
            _, stderr = proc.communicate()
            if proc.returncode != 0:
                raise SystemExit(f"{' '.join(proc.args)} failed in {tree}:\n{stderr[-3000:]}")
        per_step = (1 if independent else processes) * batch_size(tree, preset, overrides)
        rates = [_rates(out, per_step) for out in outs]
        return {"tree": str(tree), "package": package_dir(tree), "layout": f"{processes}x{threads}" + (" independent" if independent else ""),
                "steps": steps, "samples_per_s": round(sum(r[0] for r in rates), 1),
                "steady_samples_per_s": round(sum(r[1] for r in rates), 1), "load_avg_1min": round(os.getloadavg()[0], 2)}


def _rates(out: Path, per_step: int) -> tuple[float, float]:
    """(samples/s over the run, steady samples/s) of one run folder's log.jsonl."""
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    logged = [r for r in records if "samples_per_s" in r]
    # the log's samples_per_s is cumulative since the first step; the steady rate comes from the
    # steps after the first third (the store's shards are decoded once, early: a start-up cost)
    first, last = logged[len(logged) // 3], logged[-1]
    elapsed = [r["step"] * per_step / r["samples_per_s"] for r in (first, last)]
    return last["samples_per_s"], (last["step"] - first["step"]) * per_step / (elapsed[1] - elapsed[0])


def package_dir(tree: Path) -> str:
    """Where ``import causalvad`` resolves with PYTHONPATH=tree (a check that the tree is the one timed)."""
    code = "import causalvad, os; print(os.path.dirname(causalvad.__file__))"
    done = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(tree)},
                          capture_output=True, text=True, check=True, cwd=tempfile.gettempdir())
    return done.stdout.strip()


def batch_size(tree: Path, preset: str, overrides: list[str]) -> int:
    """train.batch_size of the preset with the overrides, as that tree resolves it."""
    code = ("import sys; from causalvad.engine.run_config import run_preset; "
            "print(run_preset(sys.argv[1], sys.argv[2:]).train.batch_size)")
    done = subprocess.run([sys.executable, "-c", code, preset, *overrides], env={**os.environ, "PYTHONPATH": str(tree)},
                          capture_output=True, text=True, check=True, cwd=tempfile.gettempdir())
    return int(done.stdout.strip())


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a store folder with a train split")
    p.add_argument("--trees", nargs="+", default=["."], help="source trees (folders holding the causalvad package)")
    p.add_argument("--preset", default="nano")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--layout", action="append", default=None, help="PxT: P processes with T threads each (default 1x2)")
    p.add_argument("--rounds", type=int, default=1, help="repeat the whole set, interleaved, this many times")
    p.add_argument("--independent", action="store_true",
                   help="P > 1 means P separate trainings started together (as `reproduce --jobs` runs them), not torchrun")
    p.add_argument("overrides", nargs="*", help="run config key=value")
    args = p.parse_args(argv)
    results = []
    for _ in range(args.rounds):
        for layout in args.layout or ["1x2"]:
            processes, threads = (int(x) for x in layout.lower().split("x"))
            for tree in args.trees:
                result = run_once(Path(tree).resolve(), args.data, args.preset, args.steps, processes, threads, args.overrides,
                                  independent=args.independent and processes > 1)
                print(json.dumps(result), flush=True)
                results.append(result)
    return results


if __name__ == "__main__":
    main()
