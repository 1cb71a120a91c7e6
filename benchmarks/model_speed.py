"""Time the planner on this machine: a training step (forward, loss, backward, AdamW) and the
forward latency, on hand-built samples or on a store.

    .venv/bin/python benchmarks/model_speed.py --preset nano --batch 8 --threads 2 [--data DIR] [--scis both] [key=value ...]

Prints medians and minima of the repeats (a shared CPU is noisy: the minimum is the machine's
speed, the median what a run of that length saw) and the parameters by stage.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

from causalvad.engine.run_config import run_preset
from causalvad.engine.build import build_model
from causalvad.model.losses import vad_loss
from causalvad.model.toy_samples import toy_batch
from causalvad.model.vad import count_parameters


def batches_for(cfg, batch_size: int, data: str | None, count: int):
    if data:
        from causalvad.data.batch import collate
        from causalvad.data.store import open_store

        store = open_store(data, "train")
        return [collate([store[(j * batch_size + i) % len(store)] for i in range(batch_size)]) for j in range(count)]
    images = (cfg.image_h, cfg.image_w) if cfg.bev_encoder == "camera" else None
    return [toy_batch(batch_size, images=images, num_boxes=8) for _ in range(1)]


def time_train_step(model, cfg, batches, repeats: int) -> dict:
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=2e-4, weight_decay=0.01, fused=True)  # as engine/train.py
    model.train()
    parts = []
    for r in range(repeats + 1):
        batch = batches[r % len(batches)]
        t0 = time.perf_counter()
        out = model(batch.inputs)
        t1 = time.perf_counter()
        total = vad_loss(out, batch.targets, cfg.loss)["total"]
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0, foreach=True)
        opt.step()
        t3 = time.perf_counter()
        if r:  # the first step warms up allocators and caches
            parts.append((t1 - t0, t2 - t1, t3 - t2, t3 - t0))
    names = ("forward_ms", "loss_ms", "backward_step_ms", "step_ms")
    out = {}
    for name, values in zip(names, zip(*parts)):
        out[name] = round(1000 * statistics.median(values), 1)
        out[name.replace("_ms", "_min_ms")] = round(1000 * min(values), 1)
    return out


@torch.no_grad()
def time_forward(model, inputs, repeats: int) -> dict:
    model.eval()
    model(inputs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model(inputs)
        times.append(time.perf_counter() - t0)
    return {"latency_ms": round(1000 * statistics.median(times), 1), "latency_min_ms": round(1000 * min(times), 1)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="nano")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--data", default=None, help="a store folder (train split); default: hand-built samples")
    p.add_argument("--no-train", action="store_true", help="time the batch-1 forward latency only")
    p.add_argument("--scis", choices=("none", "both"), default="none", help="both: PDM + IDM at the sites (a zero dictionary)")
    p.add_argument("overrides", nargs="*", help="run config key=value (model.*, train.*, scis.*)")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    run = run_preset(args.preset, [*args.overrides, f"scis.mode={args.scis}"])
    cfg = run.model
    model = build_model(run)
    result = {"preset": args.preset, "scis": args.scis, "overrides": args.overrides, "threads": args.threads,
              "load_avg_1min": round(os.getloadavg()[0], 2), "parameters": count_parameters(model)}
    if not args.no_train:
        result.update({"batch": args.batch, **time_train_step(model, cfg, batches_for(cfg, args.batch, args.data, 4), args.repeats)})
        result["samples_per_s"] = round(args.batch / (result["step_min_ms"] / 1000.0), 1)
        if args.data:  # what the preset's schedule costs on this store at the median step
            from causalvad.data.store import open_store

            steps = run.train.max_steps or run.train.epochs * (len(open_store(args.data, "train")) // run.train.batch_size)
            result["schedule_steps"] = steps
            result["projected_schedule_minutes"] = round(steps * result["step_ms"] / 60000.0, 1)
    one = batches_for(cfg, 1, args.data, 1)[0]
    result.update(time_forward(model, one.inputs, max(2, args.repeats // 2)))
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
