"""The cross-paradigm table of `causalvad reproduce --full` (issue 14): SCIS on VAD and on SparseDrive.

Rows: VAD, VAD + SCIS, SparseDrive, SparseDrive + SCIS, SparseDrive-I, SparseDrive-I + SCIS.
Columns: L2 and collision at 1 / 2 / 3 s and their average (val, protocol stp3, grid collision),
then the audit's event metrics on val (balanced event score, brake recall, false-brake rate,
key-frame L2: ``causalvad.audit.events``); each cell mean ± std over the seeds.

The VAD rows are reproduce's own VAD and CausalVAD runs and metrics (nothing is retrained).
The SparseDrive rows go through reproduce's machinery, passed in as ``train_jobs`` (its
side-by-side trainer: every baseline at once, then every SCIS model, up to ``--jobs`` at a time),
``dictionary_stage`` and ``evaluator`` (so every stage is skipped when its output is complete and
an interrupted run resumes), per seed and per family (SparseDrive: ``model.sparse.plan_stages=1``;
SparseDrive-I: ``plan_stages`` = ``SPARSE_I_STAGES``, 3 unless ``reproduce(sparse_i_stages=N)``):

  baseline    OUT/runs/{prefix}-s{seed}: preset ``sparse-{size}`` (reproduce's preset size), scis none
  dictionary  OUT/dictionaries/{prefix}-k10-3-6-kmeans++-s{seed}.safetensors: the same builder, from
              that baseline (each family's SCIS uses its own baseline's queries)
  + SCIS      OUT/runs/{prefix}-scis-s{seed}: trained from scratch, PDM + IDM, same loss
  evaluate    OUT/metrics/{prefix}[-scis]-s{seed}/val.json (the evaluation the VAD rows get)
  events      OUT/audit/events/{method}-s{seed}.json (+ .npz), every row, VAD's included: the audit
              (``audit.run_audit``, as Table 8) on val only, without pairs or reliance (the table
              shows the events; reliance, which runs on SparseDrive too, would cost four more
              passes per run); the same event numbers as Table 8b
  table       OUT/cross_paradigm.md and OUT/cross_paradigm.json (atomic; also tables.json's
              ``cross_paradigm``)

with ``prefix`` sparsedrive or sparsedrive-i{N}. The user's reproduce overrides apply to these
models too, as to every model; ``plan_stages`` and ``scis.mode`` are set by the row.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from causalvad.atomic import atomic_write_text
from causalvad.audit.run import AuditConfig, run_audit, save_audit
from causalvad.config import ConfigError, apply_overrides
from causalvad.engine.run_config import PRESETS, run_preset
from causalvad.filenames import seed_stem
from causalvad.jsonfile import write_json
from causalvad.reproduce.controls import stage_log
from causalvad.reproduce.parallel_training import TrainingJob
from causalvad.reproduce.seed_stats import HORIZONS, mean_std, planning_cell, split_std

ROWS = ("VAD", "VAD + SCIS", "SparseDrive", "SparseDrive + SCIS", "SparseDrive-I", "SparseDrive-I + SCIS")
VAD_METHODS = {"VAD": "VAD", "VAD + SCIS": "CausalVAD"}  # row -> reproduce's method (its runs, metrics, audits)
SPARSE_I_STAGES = 3  # SparseDrive-I's planning stages (the README's example; the paper gives no number)
EVENT_METRICS = {"balanced_event_score": "event score", "brake_recall": "brake recall",
                 "false_brake_rate": "false-brake rate", "keyframe_l2": "key-frame L2 (m)"}


def sparse_preset(preset: str) -> str:
    """The SparseDrive preset of reproduce's size: smoke -> sparse-smoke, nano -> sparse-nano."""
    name = f"sparse-{preset}"
    if name not in PRESETS:
        raise ConfigError(f"reproduce --preset {preset!r} has no SparseDrive preset {name!r}; presets: {', '.join(PRESETS)}")
    return name


def sparse_methods(plan_stages: int) -> dict[str, str]:
    """row -> the name of its runs, metrics and audits (the run folder prefix)."""
    if not isinstance(plan_stages, int) or plan_stages < 2:
        raise ValueError(f"SparseDrive-I needs at least 2 planning stages (model.sparse.plan_stages), got {plan_stages!r}")
    i = f"sparsedrive-i{plan_stages}"
    return {"SparseDrive": "sparsedrive", "SparseDrive + SCIS": "sparsedrive-scis",
            "SparseDrive-I": i, "SparseDrive-I + SCIS": f"{i}-scis"}


def train_sparse_family(preset: str, overrides, world: Path, out: Path, seeds: int, plan_stages: int,
                        train_jobs, dictionary_stage, progress: bool) -> dict[str, list[tuple[int, Path]]]:
    """{row: [(seed, run folder)]} for the four SparseDrive rows: per seed and family, the baseline,
    its dictionary and the SCIS model trained from scratch (reproduce's VAD loop, on sparse-{size}).

    ``train_jobs([TrainingJob])`` trains a list of independent runs (reproduce's, side by side
    under ``--jobs``): first every baseline, then every SCIS model once the dictionaries exist."""
    methods = sparse_methods(plan_stages)
    families = (("SparseDrive", 1), ("SparseDrive-I", plan_stages))
    name = sparse_preset(preset)
    bases = {row: run_preset(name, [*overrides, f"model.sparse.plan_stages={stages}"]) for row, stages in families}
    baselines = {(seed, row): TrainingJob(f"{methods[row]}-s{seed}", apply_overrides(bases[row], [f"train.seed={seed}", "scis.mode=none"]),
                                          world, out / "runs" / f"{methods[row]}-s{seed}")
                 for seed in range(seeds) for row, _ in families}
    stage_log(f"training the SparseDrive baselines ({name}, plan_stages 1 and {plan_stages})", progress)
    train_jobs(list(baselines.values()))
    causal = {}
    for (seed, row), baseline in baselines.items():
        stage_log(f"seed {seed}: building {row}'s confounder dictionary", progress)
        dict_cfg = apply_overrides(bases[row], [f"scis.seed={seed}"])
        path = out / "dictionaries" / f"{methods[row]}-{dict_cfg.scis.dictionary_tag}-s{seed}.safetensors"
        dictionary = dictionary_stage(baseline.run, world, path, dict_cfg, progress)
        scis_name = f"{methods[row + ' + SCIS']}-s{seed}"
        causal_cfg = apply_overrides(bases[row], [f"train.seed={seed}", "scis.mode=both", f"scis.seed={seed}"])
        causal[(seed, row)] = TrainingJob(scis_name, causal_cfg, world, out / "runs" / scis_name, dictionary)
    stage_log("training SparseDrive + SCIS and SparseDrive-I + SCIS from scratch", progress)
    train_jobs(list(causal.values()))
    runs: dict[str, list] = {row: [] for row in methods}
    for (seed, row), baseline in baselines.items():  # seed-major, so each row lists seed 0, 1, ...
        runs[row].append((seed, baseline.run))
        runs[row + " + SCIS"].append((seed, causal[(seed, row)].run))
    return runs


def event_audits(out: Path, world: Path, runs: dict[str, list[tuple[int, Path]]], progress: bool) -> dict[str, list[Path]]:
    """{method: [AUDIT.json per seed]}: ``run_audit`` of each run's final checkpoint on val (events
    only: no pairs, reliance skipped), cached in OUT/audit/events/{method}-s{seed}.json."""
    audits: dict = {}
    for method, items in runs.items():
        for seed, run in items:
            path = out / "audit" / "events" / f"{seed_stem(method, seed)}.json"
            if not path.exists():
                stage_log(f"seed {seed}: event metrics of {method} on val", progress)
                started = time.perf_counter()
                # reliance_split names no audited split: the audit skips reliance (the table does not show it) and says so in the file
                audit = run_audit(str(Path(run) / "last.pt"), world, splits=["val"],
                                  cfg=AuditConfig(seed=seed, reliance_split="none"), progress=progress)
                audit.summary["seconds"] = time.perf_counter() - started
                save_audit(path, audit)
            audits.setdefault(method, []).append(path)
    return audits


def audit_events(path) -> dict:
    """{metric: value or None} of EVENT_METRICS on val from one AUDIT.json (NaN is written as null)."""
    events = (json.loads(Path(path).read_text()).get("events") or {}).get("val") or {}
    return {m: (events.get(m) or {}).get("value") for m in EVENT_METRICS}


def cross_paradigm_table(planning: dict[str, list[dict]], events: dict[str, list[dict]] | None = None) -> dict:
    """Pure: {row: [METRICS dict per seed]} (and {row: [{event metric: value} per seed]}) ->
    {row: {L2: {h: (mean, std)}, collision: {h: (mean, std)}[, events: {metric: (mean, std)}]}},
    rows in ``planning``'s order; std over seeds with ddof 1 (0.0 for one seed)."""
    table = {}
    for row, results in planning.items():
        cell = planning_cell(results)
        if events is not None:
            seeds = events.get(row) or []
            cell["events"] = {m: mean_std([s.get(m) for s in seeds]) for m in EVENT_METRICS}
        table[row] = cell
    return table


def _fmt(mean, std, digits: int) -> str:
    if mean is None or mean != mean:
        return "–"
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None and std == std else "")


def cross_paradigm_lines(cells: dict, stds: dict, meta: dict) -> list[str]:
    """The markdown of the table: ``cells``/``stds`` are ``split_std`` of ``cross_paradigm_table``."""
    seeds = meta["seeds"]
    note = f"mean ± std over {seeds} seeds" if seeds > 1 else "1 seed (no std)"
    events = any("events" in c for c in cells.values())
    heads = [f"L2 {h} (m)" for h in HORIZONS] + [f"Col. {h} (%)" for h in HORIZONS]
    heads += list(EVENT_METRICS.values()) if events else []
    lines = [
        f"## Cross-paradigm: SCIS on VAD and on the SparseDrive family ({note}; split: val)",
        "",
        f"Presets `{meta['preset']}` (VAD) and `{meta['sparse_preset']}` (SparseDrive; SparseDrive-I: "
        f"`model.sparse.plan_stages={meta['plan_stages']}`); + SCIS: PDM + IDM with each family's own dictionary, "
        f"trained from scratch. Planning protocol {meta['protocol']}, collision {meta['collision']}; final checkpoints."
        + (" Event metrics: the causal audit on val (causalvad/audit/events.py)." if events else ""),
        "",
        f"| planner ({seeds} seed{'s' if seeds > 1 else ''}) | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(heads),
    ]
    for row, cell in cells.items():
        std = stds.get(row) or {}
        show = (lambda d, k: (d or {}).get(k)) if seeds > 1 else (lambda d, k: None)
        values = [_fmt(cell["L2"][h], show(std.get("L2"), h), 3) for h in HORIZONS]
        values += [_fmt(cell["collision"][h], show(std.get("collision"), h), 2) for h in HORIZONS]
        if events:
            values += [_fmt((cell.get("events") or {}).get(m), show(std.get("events"), m), 3) for m in EVENT_METRICS]
        lines.append(f"| {row} | " + " | ".join(values) + " |")
    return lines


def write_cross_paradigm(out: Path, cells: dict, meta: dict) -> Path:
    """OUT/cross_paradigm.md and OUT/cross_paradigm.json (means, ``std``, ``meta``), each atomic."""
    means, stds = split_std(cells)
    write_json(out / "cross_paradigm.json", {"rows": means, "std": stds, "meta": meta}, indent=1)
    path = out / "cross_paradigm.md"
    atomic_write_text(path, "\n".join(cross_paradigm_lines(means, stds, meta)) + "\n")
    return path


def cross_paradigm_stage(preset: str, overrides, world: Path, out: Path, evaluator, vad_runs: dict, seeds: int,
                         train_jobs, dictionary_stage, events: bool = True, plan_stages: int = SPARSE_I_STAGES,
                         progress: bool = True) -> tuple[dict, dict]:
    """Train (or reuse) the SparseDrive rows, score all six rows and write the table.

    ``vad_runs``: reproduce's {"VAD": [(seed, run)], "CausalVAD": [...]}; ``evaluator``: its
    ``_Evaluator``; ``train_jobs``: see ``train_sparse_family``; ``events`` False: no event columns (no audit).
    Returns ({row: cell of (mean, std)}, {row: [(seed, run)]})."""
    out = Path(out)
    methods = {**VAD_METHODS, **sparse_methods(plan_stages)}
    runs = {row: list(vad_runs[VAD_METHODS[row]]) for row in VAD_METHODS}
    runs.update(train_sparse_family(preset, overrides, world, out, seeds, plan_stages, train_jobs, dictionary_stage, progress))
    stage_log("cross-paradigm: evaluating the six planners on val", progress)
    planning = {row: [evaluator.metrics(methods[row], s, run, "val") for s, run in runs[row]] for row in ROWS}
    per_seed = None
    if events:
        audits = event_audits(out, world, {methods[row]: runs[row] for row in ROWS}, progress)
        per_seed = {row: [audit_events(p) for p in audits[methods[row]]] for row in ROWS}
    cells = cross_paradigm_table(planning, per_seed)
    meta = {"preset": preset, "sparse_preset": sparse_preset(preset), "plan_stages": plan_stages, "seeds": seeds,
            "split": "val", "protocol": "stp3", "collision": "grid", "checkpoint": "last.pt (final)",
            "events": "audit events on val (OUT/audit/events)" if events else None, "methods": methods,
            "runs": {row: [_relative(run, out) for _, run in runs[row]] for row in ROWS}}
    write_cross_paradigm(out, cells, meta)
    return cells, runs


def _relative(path, out: Path) -> str:
    try:
        return str(Path(path).relative_to(out))
    except ValueError:
        return str(path)
