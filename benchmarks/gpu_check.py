"""The Python parts of benchmarks/gpu_check.sh (issue 11): the environment, and the merge of the
stages' outputs into one JSON. Standard library only, so it runs where causalvad does not import.

    python3 benchmarks/gpu_check.py env                      # JSON: python, torch, CUDA device, missing modules
    python3 benchmarks/gpu_check.py merge WORK OUT.json      # every stage's result -> one JSON
"""

from __future__ import annotations

import datetime
import importlib
import json
import os
import platform
import sys
from pathlib import Path

# what the stages import beyond torch (pyproject's dependencies that the check's commands need)
NEEDED = ("numpy", "scipy", "yaml", "tqdm", "safetensors", "shapely", "sklearn")
STAGES = ("env", "latency_fp32", "latency_bf16", "world", "train_bf16", "train_fp32")
TINY_GOAL_MS = 60.0  # issue 11: tiny <= 60 ms per frame on an H100 (the paper: 179 ms for VAD-tiny on an RTX 3090)


def environment() -> dict:
    env = {"python": sys.version.split()[0], "executable": sys.executable, "platform": platform.platform(),
           "cpu_count": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    if hasattr(os, "sched_getaffinity"):
        env["cpu_affinity"] = len(os.sched_getaffinity(0))
    missing = []
    for name in NEEDED:
        try:
            module = importlib.import_module(name)
            env.setdefault("versions", {})[name] = getattr(module, "__version__", "?")
        except Exception as e:  # noqa: BLE001 - any import failure is what the check must report
            missing.append(f"{name} ({type(e).__name__}: {e})")
    env["missing_modules"] = missing
    try:
        import torch

        env["torch"] = torch.__version__
        env["cuda_available"] = torch.cuda.is_available()
        env["torch_threads"] = torch.get_num_threads()
        if torch.cuda.is_available():
            props = torch.cuda.get_device_properties(0)
            env.update(device=torch.cuda.get_device_name(0), cuda=torch.version.cuda,
                       cudnn=torch.backends.cudnn.version(), gpu_memory_gib=round(props.total_memory / 2**30, 1),
                       multiprocessors=props.multi_processor_count, bf16_supported=torch.cuda.is_bf16_supported())
        else:
            env["device"] = f"cpu ({platform.processor() or platform.machine()})"
    except Exception as e:  # noqa: BLE001
        env["torch"] = None
        env["torch_error"] = f"{type(e).__name__}: {e}"
    try:
        import causalvad

        env["causalvad"] = f"{causalvad.__version__} at {Path(causalvad.__file__).parent}"
    except Exception as e:  # noqa: BLE001
        env["causalvad"] = None
        env["causalvad_error"] = f"{type(e).__name__}: {e}"
    return env


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _stage(work: Path, name: str) -> dict:
    status = _read_json(work / f"{name}.status")
    if status is None:
        return {"status": "not run"}
    rc = status.get("rc")
    if status.get("skipped"):
        status["status"] = f"skipped ({status['skipped']})"
        return status
    status["status"] = "ok" if rc == 0 else ("timed out" if rc in (124, 137) else "failed")
    if rc != 0:
        status["error_tail"] = _tail(work / f"{name}.err") or _tail(work / f"{name}.out")
    return status


def _latency(result: dict | None) -> dict | None:
    if not result:
        return None
    out = {"machine": result.get("machine"), "device": result.get("device"), "amp": result.get("amp"),
           "preset": result.get("preset"), "repeats": result.get("repeats"), "batch": 1}
    for name in ("VAD", "CausalVAD"):
        if name in result:
            entry = result[name]
            out[name] = {"latency_ms": round(entry["latency_ms"], 2), "fps": round(entry["fps"], 2),
                         "peak_memory_mib": round(entry["peak_memory_mib"], 1) if "peak_memory_mib" in entry else None,
                         "parameters_M": round(entry["parameters"]["total"] / 1e6, 3)}
    if "overhead" in result:
        out["scis_overhead_pct"] = round(result["overhead"]["latency_pct"], 2)
    return out


def _training(run: Path) -> dict | None:
    """samples/s of a run folder: over the whole run (summary.json, the val pass included) and
    from the cumulative rate the log gives every few steps, over the steps after the first quarter
    (CUDA start-up and kernel choice excluded)."""
    summary = _read_json(run / "summary.json")
    config = run / "config.yaml"
    records = []
    try:
        records = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()]
        records = [r for r in records if "samples_per_s" in r and "step" in r]  # the training steps, not the val passes
    except (OSError, ValueError):
        pass
    if summary is None and not records:
        return None
    found = {}
    if config.exists():  # the few train.* values the numbers need (no yaml: standard library only)
        for line in config.read_text().splitlines():
            key, _, value = line.strip().partition(":")
            if key in ("preset", "batch_size", "amp", "device", "mode") and key not in found:
                found[key] = value.strip()
    batch = int(found["batch_size"]) if found.get("batch_size", "").isdigit() else None
    out = {"model": "VAD" if found.get("mode", "none") == "none" else f"CausalVAD ({found['mode']})", "preset": found.get("preset"),
           "amp": found.get("amp"), "steps": summary.get("steps") if summary else records[-1]["step"], "batch_size": batch}
    if summary:
        out.update(seconds=round(summary["seconds"], 2), samples_per_s_whole_run=round(summary["samples_per_s"], 1))
    if records:
        last = records[-1]
        out["samples_per_s"] = round(last["samples_per_s"], 1)  # cumulative at the last logged step, before the val pass
        out["final_loss"] = round(last["loss/total"], 4)
        early = next((r for r in records if r["step"] >= last["step"] / 4), None)
        if batch and early is not None and early is not last:
            t_early, t_last = early["step"] * batch / early["samples_per_s"], last["step"] * batch / last["samples_per_s"]
            if t_last > t_early:
                out["samples_per_s_after_warmup"] = round((last["step"] - early["step"]) * batch / (t_last - t_early), 1)
                out["warmup_steps_excluded"] = early["step"]
    return out


def merge(work: Path, out_path: Path) -> dict:
    meta = _read_json(work / "meta.json") or {}
    result = {"check": "benchmarks/gpu_check.sh", "written": datetime.datetime.now().isoformat(timespec="seconds"), **meta}
    result["environment"] = _read_json(work / "env.out")
    result["stages"] = {name: _stage(work, name) for name in STAGES}
    result["latency"] = {"fp32": _latency(_read_json(work / "latency_fp32.out")),
                         "bf16": _latency(_read_json(work / "latency_bf16.out"))}
    result["training"] = {"bf16": _training(work / "run-bf16"), "fp32": _training(work / "run-fp32")}
    goal = {"tiny_ms_per_frame_at_most": TINY_GOAL_MS}
    for amp, block in result["latency"].items():
        if block and "VAD" in block and block.get("preset") == "tiny" and str(block.get("device", "")).startswith("cuda"):
            goal[f"met_{amp}"] = {name: block[name]["latency_ms"] <= TINY_GOAL_MS for name in ("VAD", "CausalVAD") if name in block}
    result["goal"] = goal
    text = json.dumps(result, indent=1)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(".json.tmp")
    tmp.write_text(text + "\n")
    tmp.replace(out_path)
    return result


def main(argv: list[str]) -> int:
    if argv[:1] == ["env"]:
        print(json.dumps(environment(), indent=1))
        return 0
    if argv[:1] == ["merge"] and len(argv) == 3:
        print(json.dumps(merge(Path(argv[1]), Path(argv[2])), indent=1))
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
