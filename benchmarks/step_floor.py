"""How far a planner's step is from this machine's arithmetic floor: what a speed-up can still buy
without changing the model.

    .venv/bin/python benchmarks/step_floor.py --preset nano --batch 8 --threads 1 [--data DIR] [--forward-batch 1]

For a training step (forward, loss, backward, AdamW) and an inference forward (eval mode,
``torch.inference_mode``) it reports, from one ``torch.profiler`` run of ``--repeats`` steps (the
forward: at least 10):

- the step's wall time (median of the unprofiled repeats);
- the self time of the dense-arithmetic kernels (matrix products, convolutions, fused
  attention: ``DENSE_OPS``) and of everything else (element-wise work, sampling, copies, the
  matcher, the optimizer, dispatch);
- ``max_speedup_if_rest_free``: step / dense time, the speed-up if every other op cost nothing
  while the dense kernels kept their measured rate;
- the dense FLOPs of the step (``torch.utils.flop_counter``: matmuls and convolutions; attention
  inside ``scaled_dot_product_attention`` is not counted, so the floor is a lower bound), this
  machine's matmul rate at the same thread count (a 2048 x 2048 fp32 product, the best of
  ``RATE_ROUNDS``), and ``floor_ms`` = FLOPs / rate: the time no implementation of the same
  arithmetic can beat on this CPU in fp32;
- the aten calls per step (composite ops and the kernels they call alike): at batch 1 their
  fixed cost per call is where the time goes.

Run it on an idle machine: a shared CPU is noisy, and the profile is of one sitting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from model_speed import batches_for  # noqa: E402  (the same batches as the step benchmark)

from causalvad.engine.run_config import run_preset  # noqa: E402
from causalvad.engine.build import build_model  # noqa: E402
from causalvad.model.losses import vad_loss  # noqa: E402

# Kernels doing dense arithmetic at a matmul-like rate (their forward and backward forms).
DENSE_OPS = (
    "aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm", "aten::addbmm",
    "aten::mkldnn_convolution", "aten::convolution_backward", "aten::_convolution",
    "aten::_scaled_dot_product_flash_attention_for_cpu", "aten::_scaled_dot_product_flash_attention_for_cpu_backward",
)
RATE_ROUNDS = 5


def matmul_rate_gflops(size: int = 2048) -> float:
    """This machine's fp32 matmul rate (GFLOP/s) at the current thread count: best of ``RATE_ROUNDS``."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = float("inf")
    for _ in range(RATE_ROUNDS):
        t0 = time.perf_counter()
        for _ in range(4):
            a @ b
        best = min(best, (time.perf_counter() - t0) / 4)
    return 2 * size ** 3 / best / 1e9


def split_profile(prof, steps: int) -> dict:
    """Self CPU ms per step of the dense kernels and of the rest, and aten calls per step (composite and leaf ops alike)."""
    dense = rest = 0.0
    ops = 0
    for event in prof.key_averages():
        if not event.key.startswith("aten::"):
            continue
        ops += event.count
        if event.key in DENSE_OPS:
            dense += event.self_cpu_time_total
        else:
            rest += event.self_cpu_time_total
    return {"dense_ms": round(dense / 1000 / steps, 1), "rest_ms": round(rest / 1000 / steps, 1), "aten_calls": ops // steps}


def measure(run_step, repeats: int, flops_step) -> dict:
    """run_step(i) runs step i; flops_step() runs one step under the FLOP counter."""
    for i in range(2):
        run_step(i)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        run_step(i)
        times.append(time.perf_counter() - t0)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(repeats):
            run_step(i)
    counter = FlopCounterMode(display=False)
    with counter:
        flops_step()
    out = {"step_ms": round(1000 * statistics.median(times), 1), "step_min_ms": round(1000 * min(times), 1),
           **split_profile(prof, repeats), "dense_gflop": round(counter.get_total_flops() / 1e9, 3)}
    profiled = out["dense_ms"] + out["rest_ms"]
    out["dense_share"] = round(out["dense_ms"] / profiled, 3) if profiled else None
    out["max_speedup_if_rest_free"] = round(out["step_ms"] / out["dense_ms"], 2) if out["dense_ms"] else None
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="nano")
    p.add_argument("--batch", type=int, default=8, help="training batch")
    p.add_argument("--forward-batch", type=int, default=1, help="inference forward batch")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=6)
    p.add_argument("--data", default=None, help="a store folder (train split); default: hand-built samples")
    p.add_argument("overrides", nargs="*", help="run config key=value")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    run = run_preset(args.preset, args.overrides)
    cfg = run.model
    model = build_model(run)
    rate = matmul_rate_gflops()
    result = {"preset": args.preset, "threads": args.threads, "overrides": args.overrides,
              "load_avg_1min": round(os.getloadavg()[0], 2), "matmul_gflops": round(rate, 1)}

    batches = batches_for(cfg, args.batch, args.data, 4)
    opt = torch.optim.AdamW([q for q in model.parameters() if q.requires_grad], lr=2e-4, weight_decay=0.01, fused=True)

    def train_step(i: int, step_optimizer: bool = True) -> None:
        batch = batches[i % len(batches)]
        total = vad_loss(model(batch.inputs), batch.targets, cfg.loss)["total"]
        opt.zero_grad(set_to_none=True)
        total.backward()
        if step_optimizer:
            torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0, foreach=True)
            opt.step()

    model.train()
    train = measure(train_step, args.repeats, lambda: train_step(0, step_optimizer=False))
    train["floor_ms"] = round(1000 * train["dense_gflop"] / rate, 1)
    train["batch"] = args.batch
    result["train_step"] = train

    inputs = batches_for(cfg, args.forward_batch, args.data, 2)
    model.eval()

    def forward(i: int) -> None:
        with torch.inference_mode():
            model(inputs[i % len(inputs)].inputs)

    # counted with autograd on (the FLOP counter's module tracker fails under no_grad): the same arithmetic
    fwd = measure(forward, max(args.repeats, 10), lambda: model(inputs[0].inputs))
    fwd["floor_ms"] = round(1000 * fwd["dense_gflop"] / rate, 1)
    fwd["batch"] = args.forward_batch
    result["forward"] = fwd
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
