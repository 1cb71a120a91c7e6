"""`causalvad evaluate`: score a planner on a store split.

A planner is a trained run (VAD or CausalVAD), a baseline name (``constant-velocity``,
``ego-mlp``) or a predictions file. A run folder is scored by its final ``last.pt``; a
``selected.pt`` only when named. The result's ``checkpoint`` says which file was scored and how
it was chosen ("final" or "selected on train_holdout"); a checkpoint selected on the split being
scored (a legacy ``best.pt`` on val) is refused. A predictions file made on another world than ``data_dir`` is
refused (``data/fingerprint.py``); METRICS.json records the world scored on. Perturbations (the robustness suites) act on what the
model reads: ``perturb`` on its inputs, ``context_noise`` on its named planning sites.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from causalvad.data.dataset import sequential_batches
from causalvad.data.fingerprint import FIELD, check_same_world, record_of_arrays, world_record
from causalvad.data.store import frame_count, open_store
from causalvad.engine.checkpoint import check_scorable, describe_checkpoint
from causalvad.engine.inference import load_predictions, load_trained, predict
from causalvad.eval.baselines import ConstantVelocity, load_ego_mlp, save_ego_mlp, train_ego_mlp
from causalvad.eval.detection import detection_metrics_from_predictions
from causalvad.eval.grouping import group_indices
from causalvad.eval.map_ap import map_ap_from_predictions
from causalvad.eval.planning import planning_metrics
from causalvad.eval.robustness import context_noise as noise_context
from causalvad.eval.robustness import perturb_ego_velocity

BASELINES = ("constant-velocity", "ego-mlp")


def _finite_number(text: str, flag: str, spec: str, expected: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not math.isfinite(value):
        raise ValueError(f"{flag} {spec!r}: {text.strip()!r} is not a finite number; expected {expected}")
    return value


def parse_perturb(spec: str | None) -> dict | None:
    """``ego_velocity=0.5`` (a factor) or ``ego_velocity=100mps`` (a fixed speed, m/s)."""
    if not spec:
        return None
    expected = "ego_velocity=FACTOR or ego_velocity=SPEEDmps (e.g. 0.5, 100mps)"
    key, _, value = spec.partition("=")
    if key.strip() != "ego_velocity" or not value.strip():
        raise ValueError(f"--perturb {spec!r}: expected {expected}")
    value = value.strip().lower()
    if value.endswith("mps"):
        return {"fixed_mps": _finite_number(value[:-3], "--perturb", spec, expected)}
    return {"factor": _finite_number(value, "--perturb", spec, expected)}


def parse_context_noise(spec: str | None) -> dict | None:
    """``agent=0.7`` (ego-agent: the agent queries entering planning) or ``map=0.5`` (ego-map)."""
    if not spec:
        return None
    expected = "agent=MAGNITUDE or map=MAGNITUDE with MAGNITUDE >= 0 (e.g. agent=0.7)"
    key, _, value = spec.partition("=")
    if key.strip() not in ("agent", "map") or not value.strip():
        raise ValueError(f"--context-noise {spec!r}: expected {expected}")
    magnitude = _finite_number(value, "--context-noise", spec, expected)
    if magnitude < 0:
        raise ValueError(f"--context-noise {spec!r}: the magnitude is negative; expected {expected}")
    return {"target": key.strip(), "magnitude": magnitude}


def ego_mlp_file(folder, seed: int = 0) -> Path:
    """Where the ego-MLP fitted with ``seed`` lives under ``folder`` (a store, or an output folder)."""
    return Path(folder) / "baselines" / f"ego-mlp-seed{seed}.pt"


def _ego_mlp_places(data_dir, cache_dir) -> list[Path]:
    return [Path(data_dir)] + ([Path(cache_dir)] if cache_dir is not None else [])


def fitted_ego_mlp(data_dir, seed: int = 0, cache_dir=None) -> Path | None:
    """The fit of ``data_dir``'s ego-MLP: beside the store, else under ``cache_dir``; None if there is none."""
    for folder in _ego_mlp_places(data_dir, cache_dir):
        if ego_mlp_file(folder, seed).exists():
            return ego_mlp_file(folder, seed)
    return None


def fit_ego_mlp(data_dir, seed: int = 0, cache_dir=None, progress: bool = False) -> Path:
    """The named step ``causalvad fit-ego-mlp``: fit the ego-status MLP on ``data_dir``'s train
    split and write it beside the store (``DATA/baselines/ego-mlp-seed{seed}.pt``) or, where the
    store is read-only, under ``cache_dir/baselines``. A fit that exists is kept. Returns its path."""
    existing = fitted_ego_mlp(data_dir, seed, cache_dir)
    if existing is not None:
        return existing
    model = train_ego_mlp(open_store(data_dir, "train"), seed=seed, progress=progress)
    for folder in _ego_mlp_places(data_dir, cache_dir):
        path = ego_mlp_file(folder, seed)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if os.access(path.parent, os.W_OK):
                save_ego_mlp(model, path)
                return path
        except OSError:
            continue
    places = " or ".join(str(ego_mlp_file(f, seed).parent) for f in _ego_mlp_places(data_dir, cache_dir))
    raise OSError(f"ego-mlp: cannot write ego-mlp-seed{seed}.pt in {places} "
                  "(a read-only store: pass an output folder as cache_dir)")


def ego_mlp_for(data_dir, seed: int = 0, cache_dir=None):
    """The fitted ego-MLP of ``data_dir`` (``fit_ego_mlp``). Scoring never fits it: without a fit
    this is an error that names the step to run."""
    path = fitted_ego_mlp(data_dir, seed, cache_dir)
    if path is None:
        raise FileNotFoundError(f"the ego-mlp baseline of {data_dir} is not fitted for seed {seed} "
                                f"(no {ego_mlp_file(data_dir, seed)}): run `causalvad fit-ego-mlp --data {data_dir} "
                                f"--seed {seed}` first")
    return load_ego_mlp(path)


def baseline_predictions(name: str, data_dir, store, limit: int = 0, perturb: dict | None = None, seed: int = 0) -> dict:
    """Plans of a baseline planner over ``store`` (token, plan, command)."""
    if name == "constant-velocity":
        planner = ConstantVelocity()
    elif name == "ego-mlp":
        planner = ego_mlp_for(data_dir, seed=seed)
    else:
        raise ValueError(f"unknown baseline {name!r}; baselines: {', '.join(BASELINES)}")
    tokens, plans, commands = [], [], []
    with torch.no_grad():
        for batch in sequential_batches(store, 64, limit=limit):
            inputs = batch.inputs if perturb is None else perturb_ego_velocity(batch.inputs, **perturb)
            plans.append(planner.plan(inputs).float().numpy())
            tokens += batch.tokens
            commands.append(inputs.command.numpy())
    return {"token": np.array(tokens, dtype=np.str_), "plan": np.concatenate(plans), "command": np.concatenate(commands)}


def model_predictions(model, store, limit: int = 0, perturb: dict | None = None, context_noise: dict | None = None,
                      progress: bool = True, seed: int = 0) -> dict:
    transform = None if perturb is None else (lambda inputs: perturb_ego_velocity(inputs, **perturb))
    noise = contextlib.nullcontext() if context_noise is None else noise_context(model, seed=seed, **context_noise)
    with noise:
        return predict(model, store, limit=limit, progress=progress, input_transform=transform)


def align(predictions: dict, store, limit: int = 0, allow_partial: bool = True,
          source: str = "predictions") -> tuple[list, np.ndarray, np.ndarray]:
    """Samples of ``store`` in the order of ``predictions['token']``. Every token must exist
    and appear once; unless ``allow_partial``, every frame of the split (its first ``limit``)
    must be predicted. The split's tokens come from its shards' token arrays where the store can
    read them alone (``Store.tokens``); only the predicted samples are decoded."""
    n = frame_count(store, limit)
    stored = store.tokens()[:n] if callable(getattr(store, "tokens", None)) else [store[i].token for i in range(n)]
    index = {str(t): i for i, t in enumerate(stored)}
    tokens = [str(t) for t in predictions["token"]]
    missing = [t for t in tokens if t not in index]
    if missing:
        raise ValueError(f"{source}: {len(missing)} predicted tokens are not in split {store.split!r} (first: {missing[0]!r})")
    repeated = [t for t, c in Counter(tokens).items() if c > 1]
    if repeated:
        raise ValueError(f"{source}: field 'token' repeats {len(repeated)} token(s) (first: {repeated[0]!r}); "
                         "each frame must be predicted once")
    if len(tokens) < n and not allow_partial:
        absent = next(t for t in index if t not in set(tokens))
        raise ValueError(f"{source}: field 'token' covers {len(tokens)} of the {n} frames of split {store.split!r} "
                         f"(first missing: {absent!r}); predict every frame, or pass --allow-partial to score these only")
    order = np.array([index[t] for t in tokens], dtype=np.int64)
    samples = [store[i] for i in order]
    return samples, order, predictions["plan"]


def planning_by(plans: np.ndarray, samples: list, by: str, protocol: str = "stp3", collision: str = "grid") -> dict:
    """Planning metrics per group of frames: ``by`` is ``command`` (ST / LR), ``command_name`` or
    any key of the samples' ``context`` (e.g. ``intersection``, ``road_type``, ``split``)."""
    return {name: planning_metrics(plans[idx], [samples[i] for i in idx], protocol=protocol, collision=collision)
            for name, idx in group_indices(samples, by).items()}


def score(predictions: dict, samples: list, protocol: str = "stp3", collision: str = "grid", upstream: bool = True,
          group_by: tuple[str, ...] = ()) -> dict:
    """METRICS.json content for aligned predictions and samples."""
    plans = np.asarray(predictions["plan"], dtype=np.float64)
    result = {"planning": planning_metrics(plans, samples, protocol=protocol, collision=collision)}
    result["protocol"] = protocol
    result["num_frames"] = result["planning"]["num_frames"]
    result["planning_by_command"] = planning_by(plans, samples, "command", protocol, collision)
    for key in group_by:
        result.setdefault("planning_by", {})[key] = planning_by(plans, samples, key, protocol, collision)
    if upstream and "det_boxes" in predictions:
        result.update(upstream_metrics(predictions, samples))
    return result


def upstream_metrics(predictions: dict, samples: list) -> dict:
    """Detection (mAP, NDS), map (chamfer AP) and motion (minADE, minFDE, MR) blocks."""
    from causalvad.eval.motion import motion_metrics_from_predictions  # heavy: scipy

    return {
        "detection": detection_metrics_from_predictions(predictions, samples),
        "map": map_ap_from_predictions(predictions, samples),
        "motion": motion_metrics_from_predictions(predictions, samples),
    }


def evaluate(data_dir, split: str, checkpoint=None, predictions_path=None, protocol: str = "stp3", collision: str = "grid",
             perturb: str | None = None, context_noise: str | None = None, limit: int = 0, progress: bool = True,
             seed: int = 0, group_by: tuple[str, ...] = (), allow_partial: bool = False) -> dict:
    """Everything `causalvad evaluate` prints: see the module docstring. A predictions file
    must cover every frame of the split once (``allow_partial`` scores a subset, and
    ``coverage`` in the result says how much)."""
    if (checkpoint is None) == (predictions_path is None):
        raise ValueError("give exactly one of --checkpoint (a run, or constant-velocity / ego-mlp) and --predictions")
    store = open_store(data_dir, split)
    world = world_record(data_dir)
    world_check = {"status": "match", FIELD: world[FIELD]}  # predicted here, on --data itself
    perturb_args, noise_args = parse_perturb(perturb), parse_context_noise(context_noise)
    scored = None
    if predictions_path is not None:
        if perturb_args or noise_args:
            raise ValueError("--perturb and --context-noise act on a model; they cannot apply to a predictions file")
        predictions = load_predictions(predictions_path)
        world_check = check_same_world(record_of_arrays(predictions), f"predictions file {predictions_path}", data_dir,
                                       current=world)
        source = str(predictions_path)
    elif str(checkpoint) in BASELINES:
        if noise_args:
            raise ValueError(f"--context-noise acts on a model's planning queries; {checkpoint} has none")
        predictions = baseline_predictions(str(checkpoint), data_dir, store, limit=limit, perturb=perturb_args, seed=seed)
        source = str(checkpoint)
    else:
        model, _, state = load_trained(checkpoint)
        check_scorable(state, split, "evaluate")
        scored = describe_checkpoint(state)
        predictions = model_predictions(model, store, limit=limit, perturb=perturb_args, context_noise=noise_args,
                                        progress=progress, seed=seed)
        source = str(checkpoint)
    limit = limit if predictions_path is None else 0  # a predictions file is scored on what it covers of the split
    samples, _, _ = align(predictions, store, limit=limit, allow_partial=allow_partial or predictions_path is None,
                          source=f"predictions file {predictions_path}" if predictions_path is not None else source)
    result = score(predictions, samples, protocol=protocol, collision=collision, group_by=tuple(group_by))
    result.update({"split": split, "source": source, "checkpoint": scored, "perturb": perturb, "context_noise": context_noise,
                   **world, "world_check": world_check})
    expected = frame_count(store, limit)
    result["coverage"] = {"frames_predicted": len(samples), "frames_in_split": len(store), "frames_expected": expected,
                          "fraction": len(samples) / max(1, expected), "partial": len(samples) < expected}
    return result
