"""The causal audit inside `causalvad reproduce`: its worlds, its control planners and its audits.

Stages (each skipped when its output is complete, so an interrupted run resumes):

  oracle world  OUT/oracle_world: train and val of the default world's config with
                ``decorrelated=true`` (same size, same marginals, no confounding; world/oracle.py)
  pairs         OUT/pairs: the paired interventions drawn from the default world (world/pairs.py)
  controls      OUT/runs/oracle-s{seed}: VAD trained on the oracle world, scored on the default
                world's splits and pairs (the positive control); with --full the heuristic
                de-confounders the paper argues against, trained on the default world:
                OUT/runs/ego-none-s{seed} (model.ego_status=none),
                OUT/runs/ego-dropout-s{seed} (train.ego_dropout=0.5) and
                OUT/runs/keyframe-s{seed} (train.keyframe_weight=2, key-frame weighting)
  audit         OUT/audit/{method}-s{seed}.json (+ .npz; lower case, ``filenames.seed_stem``): ``causalvad.audit.run_audit`` on the
                final checkpoint of every run, and on constant velocity, the ego-MLP and the expert

All controls are trained and scored exactly like VAD: same preset, seeds, schedule, final
checkpoint. Only the training world (oracle) or one config value (heuristics) differs.
"""

from __future__ import annotations

import time
from pathlib import Path

from causalvad.audit.run import AuditConfig, run_audit, save_audit
from causalvad.config import apply_overrides
from causalvad.data.store import StoreError, open_store
from causalvad.filenames import seed_stem
from causalvad.reproduce.parallel_training import TrainingJob
from causalvad.world.generate import generate_world

ORACLE = "Oracle"
HEURISTICS = {  # name in the tables -> (run folder prefix, the one config value that differs from VAD)
    "VAD, no ego status": ("ego-none", "model.ego_status=none"),
    "VAD, ego dropout 0.5": ("ego-dropout", "train.ego_dropout=0.5"),
    # needs only observational data, so it would work on nuScenes (Wen et al.; engine/keyframe_weight.py);
    # the weight was fixed before any run (results/privileged-bite-nano.md)
    "VAD, key-frame weighting 2": ("keyframe", "train.keyframe_weight=2"),
}
REFERENCE_PLANNERS = {"ConstantVelocity": "constant-velocity", "EgoMLP": "ego-mlp", "Expert": "expert"}
SEEDLESS = ("ConstantVelocity", "Expert")  # deterministic planners: one audit stands for every seed


def oracle_world_stage(world: Path, path: Path, progress: bool) -> Path:
    """OUT/oracle_world: the default world's own config, decorrelated, train and val only."""
    from causalvad.world.pairs_store import read_world_config  # heavy: scipy, shapely

    try:
        for split in ("train", "val"):
            open_store(path, split, verify=False)
        return path
    except StoreError:
        pass
    cfg = apply_overrides(read_world_config(world), ["decorrelated=true"])
    generate_world(path, cfg, splits=["train", "val"], progress=progress)
    return path


def pairs_stage(world: Path, path: Path, preset: str, progress: bool) -> Path:
    """OUT/pairs: the paired interventions of the default world (resumes by shard)."""
    from causalvad.world.pairs import pairs_preset  # heavy: scipy, shapely
    from causalvad.world.pairs_store import generate_pairs  # heavy: scipy, shapely

    if (path / "pairs.json").exists():
        return path
    generate_pairs(world, path, pairs_preset(preset), progress=progress)
    return path


def control_jobs(base_cfg, world: Path, oracle_world: Path, out: Path, seeds: int, full: bool) -> dict:
    """{method: [(seed, TrainingJob)]}: the oracle for every seed, the heuristics with --full."""
    def job(prefix: str, seed: int, on: Path, extra: tuple = ()) -> tuple[int, TrainingJob]:
        cfg = apply_overrides(base_cfg, [f"train.seed={seed}", "scis.mode=none", *extra])
        return seed, TrainingJob(f"{prefix}-s{seed}", cfg, on, out / "runs" / f"{prefix}-s{seed}")

    jobs = {ORACLE: [job("oracle", seed, oracle_world) for seed in range(seeds)]}
    if full:
        for name, (prefix, override) in HEURISTICS.items():
            jobs[name] = [job(prefix, seed, world, (override,)) for seed in range(seeds)]
    return jobs


def audit_stage(out: Path, world: Path, pairs: Path, runs: dict, seeds: int, progress: bool) -> dict:
    """{method: [AUDIT.json path per seed]} for every trained run and every reference planner."""
    planners = {m: [(s, str(Path(run) / "last.pt")) for s, run in srcs] for m, srcs in runs.items()}
    for name, spec in REFERENCE_PLANNERS.items():
        planners[name] = [(s, spec) for s in range(1 if name in SEEDLESS else seeds)]
    audits: dict = {}
    for method, items in planners.items():
        for seed, spec in items:
            path = out / "audit" / f"{seed_stem(method, seed)}.json"
            if not path.exists():
                stage_log(f"seed {seed}: auditing {method}", progress)
                started = time.perf_counter()
                audit = run_audit(spec, world, pairs_dir=pairs, cfg=AuditConfig(seed=seed), progress=progress)
                audit.summary["seconds"] = time.perf_counter() - started
                save_audit(path, audit)
            audits.setdefault(method, []).append(path)
    return audits


def stage_log(msg: str, progress: bool) -> None:
    """One timestamped progress line of `causalvad reproduce`."""
    if progress:
        print(f"[reproduce {time.strftime('%H:%M:%S')}] {msg}", flush=True)
