"""The testbed's calibration inside `causalvad reproduce`: the interventional controls and the
privileged planner family (docs/privileged.md, docs/audit.md).

Stages (each skipped when its output is complete, so an interrupted run resumes):

  training pairs  OUT/pairs_train: do()-pairs drawn from the default world's SCM with their own
                  seed (``TRAINING_PAIRS_SEED``; the audit's pairs use the preset's seed, 0), of the
                  causes and the two spurious items the controls learn from (``TRAINING_INTERVENTIONS``)
  VAD's control   OUT/runs/interventional-s{seed}: VAD with ``train.pairs=OUT/pairs_train`` (the share
                  is ``train.pair_share``, a config value of every run), trained from scratch like VAD
  the family      OUT/runs/privileged{,-oracle,-interventional,-scis}-s{seed}: the privileged planner
                  (``privileged-<preset>``) plain, on the oracle world, with the training pairs, and with
                  SCIS's IDM at its sites (a dictionary of its own, ``scis.collect=confident``: padded
                  slots score 0; PDM is refused, it reads no logits)
  the bite        tables.json ``family``: for each family, each audit item judged against the control
                  that can refute it (``eval.family_bite``) and the share of each gap that its SCIS
                  version closes (``audit.gap_share``); with --full also VAD's heuristics' shares

The privileged family takes the user's ``train.*`` overrides (the schedule and seeds), not the
``model.*`` or ``scis.*`` ones, which are VAD's. It is audited only: it reads ground truth, so its
open-loop and closed-loop rows would compare it with the perception planners on unequal terms.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from causalvad.audit.compare import compare_audits
from causalvad.audit.gap_share import family_gap_shares
from causalvad.config import apply_overrides
from causalvad.engine.dictionary_pipeline import build_dictionary_from_checkpoint
from causalvad.engine.run_config import run_preset
from causalvad.eval.family_bite import family_bite
from causalvad.filenames import seed_stem
from causalvad.reproduce.controls import ORACLE
from causalvad.reproduce.parallel_training import TrainingJob

INTERVENTIONAL = "Interventional"  # VAD's interventional control, beside controls.ORACLE
PRIVILEGED = "Privileged"
PRIVILEGED_ORACLE = "Privileged oracle"
PRIVILEGED_INTERVENTIONAL = "Privileged interventional"
PRIVILEGED_SCIS = "Privileged + SCIS (IDM)"
TRAINING_PAIRS_SEED = 1  # never the audit's seed: training and audit pairs are checked apart (engine/pair_mix.py)
TRAINING_INTERVENTIONS = ("jaywalker", "lead_braking", "cut_in", "crossing_traffic", "crosswalk_pedestrian",
                          "crosswalk_paint", "empty_junction")
PRIVILEGED_DICTIONARY = ("scis.collect=confident",)


def training_pairs_stage(world: Path, path: Path, preset: str, progress: bool) -> Path:
    """OUT/pairs_train: the controls' do()-pairs, the preset's count per intervention (resumes by shard)."""
    from causalvad.world.pairs import pairs_preset  # heavy: scipy, shapely
    from causalvad.world.pairs_store import generate_pairs  # heavy: scipy, shapely

    if (path / "pairs.json").exists():
        return path
    pcfg = dataclasses.replace(pairs_preset(preset), seed=TRAINING_PAIRS_SEED)
    generate_pairs(world, path, pcfg, interventions=TRAINING_INTERVENTIONS, progress=progress)
    return path


def interventional_jobs(base_cfg, world: Path, out: Path, seeds: int, pairs: Path) -> list[TrainingJob]:
    """VAD's interventional control of every seed: VAD's config with the training pairs."""
    return [TrainingJob(f"interventional-s{seed}",
                        apply_overrides(base_cfg, [f"train.seed={seed}", "scis.mode=none", f"train.pairs={pairs}"]),
                        world, out / "runs" / f"interventional-s{seed}") for seed in range(seeds)]


def _privileged_cfg(preset: str, overrides, seed: int, extra: tuple = ()):
    train_overrides = [o for o in overrides if o.split("=", 1)[0].strip().startswith("train.")]
    return run_preset(f"privileged-{preset}", [*train_overrides, f"train.seed={seed}", *extra])


def privileged_jobs(preset: str, overrides, world: Path, oracle_world: Path, out: Path, seeds: int,
                    pairs: Path) -> dict[str, list[TrainingJob]]:
    """{name: [TrainingJob per seed]}: the plain privileged planner and its two controls."""
    variants = {PRIVILEGED: (world, ()), PRIVILEGED_ORACLE: (oracle_world, ()),
                PRIVILEGED_INTERVENTIONAL: (world, (f"train.pairs={pairs}",))}
    jobs = {}
    for name, (on, extra) in variants.items():
        jobs[name] = [TrainingJob(seed_stem(name, seed), _privileged_cfg(preset, overrides, seed, extra), on,
                                  out / "runs" / seed_stem(name, seed)) for seed in range(seeds)]
    return jobs


def privileged_scis_jobs(preset: str, overrides, world: Path, out: Path, plain: list[TrainingJob],
                         progress: bool, build: bool = True) -> list[TrainingJob]:
    """The privileged planner + IDM of every seed, from scratch, each on a dictionary built from
    that seed's trained plain planner (OUT/dictionaries/privileged-s{seed}.safetensors);
    ``build``: build the dictionaries that do not exist yet (else only name them)."""
    jobs = []
    for seed, job in enumerate(plain):
        path = out / "dictionaries" / f"privileged-s{seed}.safetensors"
        if build and not path.exists():
            build_dictionary_from_checkpoint(Path(job.run) / "last.pt", world, path,
                                             [*PRIVILEGED_DICTIONARY, f"scis.seed={seed}"], progress=progress)
        cfg = _privileged_cfg(preset, overrides, seed, (*PRIVILEGED_DICTIONARY, "scis.mode=idm", f"scis.seed={seed}"))
        jobs.append(TrainingJob(f"privileged-scis-s{seed}", cfg, world, out / "runs" / f"privileged-scis-s{seed}", path))
    return jobs


def family_tables(audits: dict, heuristics=()) -> dict:
    """tables.json's ``family`` block from {planner: [AUDIT.json per seed]}: per family its bite
    (against the plain planner, each item by its own control) and the gap shares of its SCIS
    version and, for VAD, of the ``heuristics`` audited beside it (``reproduce --full``).

    Returns {'VAD': {...}, 'Privileged': {...}}, each {'planners', 'candidates', 'bite', 'gap_shares',
    'comparison' (the privileged family's own; VAD's is Table 8's)}."""
    families = {
        "VAD": ("VAD", ORACLE, INTERVENTIONAL, "CausalVAD", [h for h in heuristics if h in audits]),
        PRIVILEGED: (PRIVILEGED, PRIVILEGED_ORACLE, PRIVILEGED_INTERVENTIONAL, PRIVILEGED_SCIS, []),
    }
    result = {}
    for family, (plain, oracle, interventional, scis, others) in families.items():
        candidates = [scis, *others]
        members = {name: audits[name] for name in (plain, oracle, interventional, *candidates)}
        comparison = compare_audits(members, reference=plain)
        bite = family_bite(comparison, interventional=interventional, oracle=oracle)
        result[family] = {"planners": {"plain": plain, "oracle": oracle, "interventional": interventional, "scis": scis},
                          "candidates": candidates, "bite": bite,
                          "gap_shares": family_gap_shares(members, bite, candidates),
                          "comparison": comparison if family != "VAD" else None}
    return result
