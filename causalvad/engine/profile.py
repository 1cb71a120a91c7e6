"""Parameters by stage and forward latency (median of repeated batch-1 runs) on this machine: CPU or
CUDA, fp32 or bf16 autocast (`causalvad profile --device cuda --amp bf16`)."""

from __future__ import annotations

import dataclasses
import math
import platform
import statistics
import time

import torch

from causalvad.data.batch import Inputs, PrivilegedView
from causalvad.engine.build import build_model
from causalvad.engine.precision import autocast, check_amp
from causalvad.engine.run_config import RunConfig
from causalvad.model.privileged import count_parameters as count_privileged
from causalvad.model.sparse.model import count_parameters as count_sparse
from causalvad.model.vad import count_parameters


def parameter_counter(cfg: RunConfig):
    """``count_parameters`` of ``cfg``'s planner (VAD's stages, or SparseDrive's: model/sparse/model.py)."""
    if cfg.model.arch == "sparsedrive":
        return count_sparse
    if cfg.model.arch == "privileged":
        return count_privileged
    return count_parameters


def dummy_inputs(cfg: RunConfig, batch_size: int = 1):
    """Inputs of the right shapes for ``cfg.model`` (random sensors, zero ego state)."""
    m = cfg.model
    b = batch_size
    inputs = Inputs(
        ego_status=torch.zeros(b, 5), can_bus=torch.zeros(b, 18), ego_history=torch.zeros(b, 4, 2),
        command=torch.full((b,), 2, dtype=torch.int64), ego_pose=torch.zeros(b, 3, dtype=torch.float64),
        scene_start=torch.ones(b, dtype=torch.bool),
    )
    if m.bev_encoder == "camera":
        inputs.images = torch.randint(0, 255, (b, 6, 3, m.image_h, m.image_w), dtype=torch.uint8)
        intrinsics, cam2ego = camera_rig(m.image_h, m.image_w)
        inputs.intrinsics = intrinsics.expand(b, 6, 3, 3).clone()
        inputs.cam2ego = cam2ego.expand(b, 6, 4, 4).clone()
    else:
        inputs.raster = torch.rand(b, m.raster_channels, 100, 100)
    if m.arch == "privileged":  # every slot filled: the planner's most expensive frame

        q, n = m.num_object_queries, m.num_map_queries
        boxes = torch.cat([torch.rand(b, q, 2) * 20 - 10, torch.full((b, q, 4), 1.5), torch.zeros(b, q, 1)], -1)
        inputs.privileged = PrivilegedView(
            boxes=boxes, velocities=torch.zeros(b, q, 2), labels=torch.zeros(b, q, dtype=torch.int64),
            box_mask=torch.ones(b, q, dtype=torch.bool), map_polylines=torch.rand(b, n, 20, 2) * 20 - 10,
            map_labels=torch.zeros(b, n, dtype=torch.int64), map_mask=torch.ones(b, n, dtype=torch.bool),
            agent_history=torch.zeros(b, q, 4, 2))
    return inputs


def camera_rig(height: int, width: int):
    """Six pinhole cameras in nuScenes order at 1.6 m, yawed 0, -55, 55, 180, 110, -110 degrees
    from the ego's forward axis, 70 degree horizontal field of view: (6,3,3), (6,4,4)."""
    yaws = [0.0, -55.0, 55.0, 180.0, 110.0, -110.0]
    focal = (width / 2) / math.tan(math.radians(35.0))
    intrinsics = torch.tensor([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1.0]]).expand(6, 3, 3).clone()
    cam2ego = torch.zeros(6, 4, 4)
    for i, yaw in enumerate(yaws):
        a = math.radians(yaw)
        forward = torch.tensor([-math.sin(a), math.cos(a), 0.0])  # ego frame: y forward, yaw to the left
        right = torch.tensor([math.cos(a), math.sin(a), 0.0])
        down = torch.tensor([0.0, 0.0, -1.0])
        cam2ego[i, :3, 0], cam2ego[i, :3, 1], cam2ego[i, :3, 2] = right, down, forward
        cam2ego[i, :3, 3] = torch.tensor([0.0, 0.0, 1.6]) + 0.5 * forward
        cam2ego[i, 3, 3] = 1.0
    return intrinsics[None], cam2ego[None]


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


@torch.no_grad()
def latency_ms(model: torch.nn.Module, inputs, repeats: int = 10, warmup: int = 2, device="cpu", amp: str = "none") -> float:
    """Median wall time (ms) of ``repeats`` forwards of ``model`` on ``inputs`` after ``warmup``
    untimed ones, on ``device`` (CUDA work is synchronised before each clock read) under ``amp``."""
    model.eval()
    with autocast(device, amp):
        for _ in range(warmup):
            model(inputs)
        _sync(device)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            model(inputs)
            _sync(device)
            times.append((time.perf_counter() - start) * 1000.0)
    return statistics.median(times)


def _machine(device) -> str:
    device = torch.device(device)
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, CUDA {torch.version.cuda}, torch {torch.__version__}"
    return f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, torch {torch.__version__}"


def profile(cfg: RunConfig, repeats: int = 10, compare_scis: bool = True, device="cpu", amp: str = "none",
            warmup: int | None = None) -> dict:
    """Parameters and latency of ``cfg`` and, side by side in the same process, of the same
    model with SCIS (both PDM and IDM) attached, so the overhead is measured on one machine.

    ``device`` cpu or cuda; ``amp`` none (fp32) or bf16 (autocast); ``warmup`` untimed forwards
    (default 2 on CPU, 5 on CUDA: cuDNN picks its kernels on the first ones). Each model's entry
    has latency_ms, fps (1000 / latency) and, on CUDA, peak_memory_mib (the most memory torch
    held during that model's forwards, its weights included)."""
    check_amp(amp, "--amp")
    asked = device
    try:
        device = torch.device(device)
    except RuntimeError:
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device is {str(asked)!r}; expected cpu or cuda (cuda:N for one of several GPUs)")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: torch {torch.__version__} sees no CUDA device on this machine")
    warmup = (5 if device.type == "cuda" else 2) if warmup is None else warmup
    torch.manual_seed(0)
    result = {"machine": _machine(device), "device": str(device), "amp": amp, "preset": cfg.preset, "repeats": repeats}
    # the entries keep their names VAD / CausalVAD (the baseline and +SCIS) whatever the planner;
    # "arch" says which family the preset builds
    result["arch"] = cfg.model.arch
    counter = parameter_counter(cfg)
    variants = [("VAD", dataclasses.replace(cfg, scis=dataclasses.replace(cfg.scis, mode="none")))]
    if compare_scis:
        mode = "idm" if cfg.model.arch == "privileged" else "both"  # the privileged planner has no logits for PDM
        variants.append(("CausalVAD", dataclasses.replace(cfg, scis=dataclasses.replace(cfg.scis, mode=mode))))
    inputs = dummy_inputs(cfg).to(device)
    for name, variant in variants:
        model = build_model(variant)
        entry = {"parameters": counter(model)}
        model = model.to(device)
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
        entry["latency_ms"] = latency_ms(model, inputs, repeats, warmup=warmup, device=device, amp=amp)
        entry["fps"] = 1000.0 / entry["latency_ms"]
        if device.type == "cuda":
            entry["peak_memory_mib"] = torch.cuda.max_memory_allocated(device) / 2**20
        result[name] = entry
        del model
    if compare_scis:
        base, scis = result["VAD"], result["CausalVAD"]
        result["overhead"] = {
            "parameters": scis["parameters"]["total"] - base["parameters"]["total"],
            "latency_ms": scis["latency_ms"] - base["latency_ms"],
            "latency_pct": 100.0 * (scis["latency_ms"] - base["latency_ms"]) / base["latency_ms"],
        }
    return result


def format_profile(result: dict) -> str:
    amp = f", {result['amp']} autocast" if result.get("amp", "none") != "none" else ""
    lines = [f"preset {result['preset']} on {result['machine']} ({result.get('device', 'cpu')}{amp}; median of "
             f"{result['repeats']} batch-1 forwards)"]
    names = [n for n in ("VAD", "CausalVAD") if n in result]
    sparse = result.get("arch") == "sparsedrive"
    heads = {"VAD": "SparseDrive", "CausalVAD": "+SCIS"} if sparse else {}
    lines.append(f"{'stage':<16}" + "".join(f"{heads.get(n, n):>14}" for n in names))
    for stage in result[names[0]]["parameters"]:
        lines.append(f"{stage:<16}" + "".join(f"{result[n]['parameters'][stage] / 1e6:>13.3f}M" for n in names))
    lines.append(f"{'latency':<16}" + "".join(f"{result[n]['latency_ms']:>12.1f}ms" for n in names))
    lines.append(f"{'FPS':<16}" + "".join(f"{1000.0 / result[n]['latency_ms']:>14.1f}" for n in names))
    if all("peak_memory_mib" in result[n] for n in names):
        lines.append(f"{'peak memory':<16}" + "".join(f"{result[n]['peak_memory_mib']:>11.0f}MiB" for n in names))
    if "overhead" in result:
        o = result["overhead"]
        lines.append(f"SCIS overhead: {o['parameters'] / 1e6:+.3f} M parameters, {o['latency_ms']:+.1f} ms ({o['latency_pct']:+.1f} %)")
    return "\n".join(lines)
