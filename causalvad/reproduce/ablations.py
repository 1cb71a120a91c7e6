"""`reproduce --full`'s ablations (the paper's Tables 5-7 and the collection rule) and the
confounder dictionaries every CausalVAD of `reproduce` is trained on.

Each ablation variant is a CausalVAD trained from scratch on a dictionary of its own, built from
the same seed's VAD baseline; the variant equal to the base config is CausalVAD itself and reuses
its runs (``is_causalvad_variant``).
"""

from __future__ import annotations

from pathlib import Path

from causalvad.config import apply_overrides
from causalvad.engine.dictionary_pipeline import build_dictionary_from_checkpoint
from causalvad.reproduce.parallel_training import TrainingJob
from causalvad.reproduce.seed_stats import planning_cell as _planning_cell
from causalvad.scis.cluster import ClusteringError

DEFAULT_DICTIONARY = ((10, 3, 6), "kmeans++")
ABLATION_MODES = {"PDM only": "pdm", "IDM only": "idm", "PDM + IDM": "both"}
ABLATION_SIZES = ((5, 2, 3), (10, 3, 6), (20, 5, 10))
ABLATION_ALGORITHMS = ("kmeans", "kmedoids", "kmeans++")
ABLATION_COLLECT = ("all", "confident", "matched")  # which queries the dictionary clusters (scis.collect)


def dictionary_path(out: Path, cfg) -> Path:
    """Where ``reproduce`` keeps the dictionary that ``cfg``'s SCIS settings build:
    OUT/dictionaries/k10-3-6-kmeans++-s0.safetensors (sizes, algorithm, seed)."""
    return out / "dictionaries" / f"{cfg.scis.dictionary_tag}-s{cfg.scis.seed}.safetensors"


def dictionary_stage(baseline_run: Path, world: Path, path: Path, cfg, progress: bool) -> Path:
    """Build ``path`` from the baseline's final checkpoint (``last.pt``) with ``cfg``'s SCIS
    sizes, algorithm, collection rule and seed, unless it exists. ``ClusteringError`` when the
    rule keeps fewer queries of a set than its k (e.g. ``confident`` on a smoke baseline)."""
    if path.exists():
        return path
    scis = cfg.scis
    overrides = [f"scis.k=[{','.join(map(str, scis.k))}]", f"scis.algorithm={scis.algorithm}", f"scis.collect={scis.collect}",
                 f"scis.seed={scis.seed}"]
    build_dictionary_from_checkpoint(Path(baseline_run) / "last.pt", world, path, overrides, progress=progress)
    return path


def is_causalvad_variant(base_cfg, mode: str, k, algorithm: str, collect: str = "all") -> bool:
    """Whether an ablation variant is the CausalVAD that ``reproduce`` trains anyway (both modules,
    the base config's dictionary sizes, algorithm and collection rule), so its row reuses those runs."""
    return (mode, tuple(k), algorithm, collect) == ("both", tuple(base_cfg.scis.k), base_cfg.scis.algorithm, base_cfg.scis.collect)


def ablations(base_cfg, world: Path, out: Path, evaluator, runs: dict, train_jobs,
               progress: bool) -> dict:
    """PDM/IDM, dictionary sizes, clustering algorithms and which queries the dictionary clusters;
    each a CausalVAD trained from scratch (all of them through ``train_jobs``, side by side under
    ``--jobs``, once their dictionaries exist). A variant whose dictionary cannot be built (its
    rule keeps too few queries of some seed's baseline) is not trained: its row is left out of the
    table and ``ablation_not_built`` {table: {row: reason}} says why."""
    k0, algorithm0 = DEFAULT_DICTIONARY
    collect0 = base_cfg.scis.collect
    variants = {("ablation_modules", label): (mode, k0, algorithm0, collect0) for label, mode in ABLATION_MODES.items()}
    variants.update({("ablation_dictionary_size", f"({k[0]},{k[1]},{k[2]})"): ("both", k, algorithm0, collect0)
                     for k in ABLATION_SIZES})
    variants.update({("ablation_clustering", algorithm): ("both", k0, algorithm, collect0) for algorithm in ABLATION_ALGORITHMS})
    variants.update({("ablation_collect", collect): ("both", k0, algorithm0, collect) for collect in ABLATION_COLLECT})
    trained: dict = {}  # (mode, k, algorithm, collect) -> (name, [(seed, run)]); the default variant is CausalVAD itself
    not_built: dict = {}  # (mode, k, algorithm, collect) -> why its dictionary could not be built
    jobs: list[TrainingJob] = []
    for key in dict.fromkeys((m, tuple(k), a, c) for m, k, a, c in variants.values()):
        mode, k, algorithm, collect = key
        if is_causalvad_variant(base_cfg, mode, k, algorithm, collect):
            continue
        variant = [f"scis.k=[{','.join(map(str, k))}]", f"scis.algorithm={algorithm}", f"scis.collect={collect}",
                   f"scis.mode={mode}"]
        name = f"ablation-{mode}-{apply_overrides(base_cfg, variant).scis.dictionary_tag}"
        seeded: list[tuple[int, TrainingJob]] = []
        try:
            for seed, vad in runs["VAD"]:
                cfg = apply_overrides(base_cfg, [*variant, f"scis.seed={seed}", f"train.seed={seed}"])
                dictionary = dictionary_stage(vad, world, dictionary_path(out, cfg), cfg, progress)
                seeded.append((seed, TrainingJob(f"{name}-s{seed}", cfg, world, out / "runs" / f"{name}-s{seed}", dictionary)))
        except ClusteringError as e:
            not_built[key] = f"seed {seed}'s dictionary: {e}"
            continue
        jobs += [job for _, job in seeded]
        trained[key] = (name, [(seed, job.run) for seed, job in seeded])
    train_jobs(jobs)

    result = {"ablation_modules": {}, "ablation_dictionary_size": {}, "ablation_clustering": {}, "ablation_collect": {}}
    for (table, label), (mode, k, algorithm, collect) in variants.items():
        key = (mode, tuple(k), algorithm, collect)
        if key in not_built:
            result.setdefault("ablation_not_built", {}).setdefault(table, {})[label] = not_built[key]
            continue
        name, items = trained.get(key, ("CausalVAD", runs["CausalVAD"]))
        result[table][label] = _planning_cell([evaluator.metrics(name, s, run, "val") for s, run in items])
    return result
