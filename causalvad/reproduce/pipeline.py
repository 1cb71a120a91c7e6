"""`causalvad reproduce`: the paper's pipeline and tables on the embedded world, resumable.

Stages (each skipped when its output is already complete, so an interrupted run resumes):

  world        OUT/world (or --data): train, val and the counterfactual suites
  baseline     OUT/runs/vad-s{seed}: VAD trained from scratch (scis none)
  dictionary   OUT/dictionaries/...-s{seed}.safetensors: K-means++ over the baseline's queries
  causalvad    OUT/runs/causalvad-s{seed}: VAD + PDM + IDM trained from scratch, same loss
  evaluate     OUT/metrics/{method}-s{seed}/{split}[__{condition}].json for every table cell
               (every file name under OUT lower case: ``filenames.seed_stem``, 'VAD' -> vad-s0)
  cross        (--full) SparseDrive and SparseDrive-I, each without and with SCIS, beside VAD and
               CausalVAD: OUT/cross_paradigm.md and .json (reproduce/cross_paradigm.py)
  report       OUT/report.md, OUT/tables.json, OUT/figures/*.png

The audit's stages (oracle world, oracle runs, pairs, audits) are in reproduce/controls.py; the
interventional controls, the privileged planner family and each family's bite in
reproduce/family.py; the ablations and the dictionaries in reproduce/ablations.py. With ``jobs`` > 1
every seed's VAD, oracle and privileged planners train side by side, then VAD's interventional
control, CausalVAD and the privileged interventional control and + SCIS train in a worker process
while this one builds the dictionaries (before the worker reaches the first run that needs one)
and scores everything that needs none of them (reproduce/parallel_training.py); ``--full``'s ablation
models, SparseDrive baselines and SparseDrive + SCIS models each train side by side.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import torch

from causalvad.audit.compare import compare_audits
from causalvad.config import apply_overrides
from causalvad.data.fingerprint import world_record
from causalvad.data.out_folder import check_out_folder
from causalvad.filenames import seed_stem
from causalvad.data.store import StoreError, open_store
from causalvad.engine.checkpoint import check_scorable, describe_checkpoint, load_checkpoint
from causalvad.engine.inference import load_trained
from causalvad.engine.inference import save_predictions as save
from causalvad.engine.run_config import run_preset
from causalvad.eval.evaluate import (
    align,
    baseline_predictions,
    fit_ego_mlp,
    model_predictions,
    parse_context_noise,
    parse_perturb,
    score,
)
from causalvad.eval.verdicts import claim_verdicts, testbed_bites
from causalvad.jsonfile import write_json
from causalvad.reproduce import controls, family
from causalvad.reproduce.ablations import ablations, dictionary_path, dictionary_stage
from causalvad.reproduce.closed_loop_tables import closed_loop_tables
from causalvad.reproduce.controls import stage_log as _log
from causalvad.reproduce.cross_paradigm import SPARSE_I_STAGES, VAD_METHODS, cross_paradigm_stage
from causalvad.reproduce.parallel_training import TrainingJob, train_beside, train_side_by_side
from causalvad.reproduce.report import write_figures, write_report
from causalvad.reproduce.seed_stats import mean_std as _mean_std
from causalvad.reproduce.seed_stats import planning_cell as _planning_cell
from causalvad.reproduce.seed_stats import split_std as _split_std
from causalvad.world.config import world_preset
from causalvad.world.generate import generate_world
from causalvad.world.stats import compare_world_stats

COUNTERFACTUAL_SPLITS = ("cf_empty_intersection", "cf_midblock_brake", "cf_jaywalk", "cf_cones_alone", "cf_cut_in")
EGO_VELOCITY = {"x0.0": "ego_velocity=0.0", "x0.5": "ego_velocity=0.5", "x1.5": "ego_velocity=1.5", "100 m/s": "ego_velocity=100mps"}
CONTEXT_NOISE = {f"{target} x{m}": f"{target}={m}" for target in ("agent", "map") for m in (0.5, 0.7, 0.9)}
BASELINES = {"ConstantVelocity": "constant-velocity", "EgoMLP": "ego-mlp"}
HIGHWAY_EPISODES = {"smoke": (1, ("intersection-v1",)), "nano": (10, ("intersection-v1", "roundabout-v0", "merge-v0", "highway-v0"))}
CLOSED_LOOP_ROUTES = {"smoke": {False: 2, True: 3}, "nano": {False: 20, True: 100}}  # routes per planner: {full: routes}


def _world_ready(world: Path) -> bool:
    try:
        for split in ("train", "val", *COUNTERFACTUAL_SPLITS):
            open_store(world, split, verify=False)
        return True
    except StoreError:
        return False


def final_checkpoint(run: Path) -> Path:
    """The checkpoint every table scores: the final one (VAD reports the last epoch). A selected
    checkpoint is never scored here (a legacy ``best.pt`` was chosen on val, the split scored
    here); tables.json's ``meta.checkpoints`` and every metrics file name the file scored."""
    return Path(run) / "last.pt"


class _Evaluator:
    """Caches one METRICS json per (method, seed, split, condition)."""

    def __init__(self, out: Path, world: Path, progress: bool):
        self.out, self.world, self.progress = out, world, progress
        self.models: dict = {}
        self.states: dict = {}
        self.configs: dict = {}

    def _model(self, run: Path):
        if run not in self.models:
            model, cfg, state = load_trained(final_checkpoint(run))
            self.models[run], self.states[run], self.configs[run] = model, state, cfg
            scored = describe_checkpoint(state)
            _log(f"scoring {scored['file']} ({scored['chosen']}, step {scored['step']})", self.progress)
        return self.models[run]

    def checkpoint_record(self, run: Path, split: str) -> dict:
        """The checkpoint scored for ``run`` (refused if it was selected on ``split``)."""
        self._model(run)
        check_scorable(self.states[run], split, "reproduce")
        return describe_checkpoint(self.states[run])

    def metrics(self, method: str, seed: int, source, split: str, perturb=None, noise=None, save_predictions=False) -> dict:
        condition = perturb or noise
        name = split + (f"__{condition.replace('=', '-')}" if condition else "")
        path = self.out / "metrics" / seed_stem(method, seed) / f"{name}.json"
        if path.exists():
            return json.loads(path.read_text())
        store = open_store(self.world, split, verify=False)
        scored = self.checkpoint_record(source, split) if isinstance(source, Path) else None
        started = time.perf_counter()
        if isinstance(source, Path):
            preds = model_predictions(self._model(source), store, perturb=parse_perturb(perturb),
                                      context_noise=parse_context_noise(noise), progress=self.progress, seed=seed)
        else:
            if source == "ego-mlp":
                fit_ego_mlp(self.world, seed)  # the named fit step, where the baseline is first scored
            preds = baseline_predictions(source, self.world, store, perturb=parse_perturb(perturb), seed=seed)
        seconds = time.perf_counter() - started
        samples, _, _ = align(preds, store)
        result = score(preds, samples, upstream=condition is None and split == "val")
        result.update({"split": split, "method": method, "seed": seed, "condition": condition, "checkpoint": scored,
                       "predict_seconds": seconds, "frames_per_second": len(samples) / max(seconds, 1e-9)})
        world = world_record(self.world)
        result.update(world)
        write_json(path, result, indent=1)
        if save_predictions:
            save(self.out / "predictions" / seed_stem(method, seed) / f"{name}.npz", preds, world=world)
        return result


def _seed_runs(jobs: list[TrainingJob]) -> list[tuple[int, Path]]:
    """[(seed, run folder)] of one method's jobs, listed seed 0, 1, ..."""
    return [(seed, job.run) for seed, job in enumerate(jobs)]


def _vad_jobs(base_cfg, world: Path, out: Path, seeds: int) -> list[TrainingJob]:
    """The VAD baseline of every seed (scis none): it needs nothing but the world."""
    return [TrainingJob(f"vad-s{seed}", apply_overrides(base_cfg, [f"train.seed={seed}", "scis.mode=none"]), world,
                        out / "runs" / f"vad-s{seed}") for seed in range(seeds)]


def _causal_jobs(base_cfg, world: Path, out: Path, vads: list[TrainingJob], progress: bool, build: bool = True) -> list[TrainingJob]:
    """CausalVAD of every seed, from scratch, on each seed's confounder dictionary from its trained
    VAD; ``build``: build the dictionaries that do not exist yet (else only name them)."""
    causal_jobs = []
    for seed, vad in enumerate(vads):
        dict_cfg = apply_overrides(base_cfg, [f"scis.seed={seed}"])
        dictionary = dictionary_path(out, dict_cfg)
        if build and not dictionary.exists():
            _log(f"seed {seed}: building the confounder dictionary", progress)
            dictionary_stage(vad.run, world, dictionary, dict_cfg, progress)
        causal_cfg = apply_overrides(base_cfg, [f"train.seed={seed}", "scis.mode=both", f"scis.seed={seed}"])
        causal_jobs.append(TrainingJob(f"causalvad-s{seed}", causal_cfg, world, out / "runs" / f"causalvad-s{seed}", dictionary))
    return causal_jobs


def _planning_tables(evaluator: _Evaluator, sources: dict, runs: dict) -> dict:
    """The open-loop tables (every METRICS file cached by the evaluator): main, scene
    generalisation, ego status, context noise, counterfactual suites, upstream."""
    tables: dict = {}
    tables["main"] = {m: _planning_cell([evaluator.metrics(m, s, src, "val", save_predictions=m in runs) for s, src in srcs])
                      for m, srcs in sources.items()}
    tables["scene_generalization"] = {
        m: {g: _planning_cell([evaluator.metrics(m, s, src, "val")["planning_by_command"] for s, src in srcs], block=g)
            for g in ("ST", "LR")}
        for m, srcs in sources.items()
    }
    tables["ego_status"] = {
        m: {label: _planning_cell([evaluator.metrics(m, s, src, "val", perturb=spec) for s, src in srcs])
            for label, spec in {"clean": None, **EGO_VELOCITY}.items()}
        for m, srcs in sources.items()
    }
    tables["context_noise"] = {
        m: {label: _planning_cell([evaluator.metrics(m, s, src, "val", noise=spec) for s, src in srcs])
            for label, spec in {"clean": None, **CONTEXT_NOISE}.items()}
        for m, srcs in runs.items()
    }
    tables["counterfactual"] = {
        m: {split: _planning_cell([evaluator.metrics(m, s, src, split, save_predictions=m in runs) for s, src in srcs])
            for split in ("val", *COUNTERFACTUAL_SPLITS)}
        for m, srcs in sources.items()
    }
    tables["upstream"] = {m: _upstream_cell([evaluator.metrics(m, s, src, "val") for s, src in srcs]) for m, srcs in runs.items()}
    return tables


def reproduce(preset: str, out, seeds: int = 1, full: bool = False, data_dir=None, overrides=(), progress: bool = True,
              closed_loop: bool = False, sparse_i_stages: int = SPARSE_I_STAGES, jobs: int = 1) -> Path:
    """``sparse_i_stages``: the planning stages of the cross-paradigm table's SparseDrive-I rows (``--full`` only).
    ``jobs``: trainings that need nothing but a world (every seed's VAD and controls) run at most
    this many at once, torch's threads split between them (reproduce/parallel_training.py); then the
    CausalVAD runs train in worker processes while this one scores everything else on the
    threads left. 1: one training at a time with every thread, then the scoring."""
    if seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {seeds}")
    out = Path(out)
    check_out_folder(out, "reproduce", "a reproduce folder")  # every input is checked before anything is made
    world = Path(data_dir) if data_dir else out / "world"
    if data_dir and not _world_ready(world):
        raise ValueError(f"--data {world}: not a complete world store (needs train, val and {', '.join(COUNTERFACTUAL_SPLITS)})")
    base_cfg = run_preset(preset, overrides)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if not _world_ready(world):
        _log(f"generating the {preset} world in {world}", progress)
        generate_world(world, world_preset(preset), progress=progress)
    evaluator = _Evaluator(out, world, progress)
    threads = torch.get_num_threads()

    def train_jobs(independent: list[TrainingJob]) -> None:  # up to `jobs` at once, the threads split between them
        train_side_by_side(independent, jobs, threads, progress, log=_log)

    # The audit's controls: the oracle (VAD on the decorrelated world) for every seed, the
    # heuristic de-confounders with --full; all scored on the default world like VAD. They, the
    # VAD baselines and the privileged family need nothing but their worlds and the training
    # pairs, so they train side by side. CausalVAD (it needs VAD's dictionary), VAD's
    # interventional control and the privileged planner + SCIS then train beside the scoring.

    _log("the oracle world (the default world's marginals, decorrelated)", progress)
    oracle_world = controls.oracle_world_stage(world, out / "oracle_world", progress)
    _log("the controls' training pairs (do()-pairs of the train SCM, a seed apart from the audit's)", progress)
    pairs_train = family.training_pairs_stage(world, out / "pairs_train", preset, progress)
    control_jobs = controls.control_jobs(base_cfg, world, oracle_world, out, seeds, full)
    privileged_jobs = family.privileged_jobs(preset, overrides, world, oracle_world, out, seeds, pairs_train)
    vads = _vad_jobs(base_cfg, world, out, seeds)
    train_jobs([*vads, *(job for items in control_jobs.values() for _, job in items),
                *privileged_jobs[family.PRIVILEGED], *privileged_jobs[family.PRIVILEGED_ORACLE]])
    causal_jobs = _causal_jobs(base_cfg, world, out, vads, progress, build=False)
    interventional_jobs = family.interventional_jobs(base_cfg, world, out, seeds, pairs_train)
    privileged_plain = privileged_jobs[family.PRIVILEGED]
    privileged_jobs[family.PRIVILEGED_SCIS] = family.privileged_scis_jobs(preset, overrides, world, out, privileged_plain,
                                                                          progress, build=False)

    def build_dictionaries() -> None:  # beside the first background training, which needs none
        from threadpoolctl import threadpool_limits  # scikit-learn's: its k-means must not spin on the worker's core

        with threadpool_limits(limits=torch.get_num_threads()):
            _causal_jobs(base_cfg, world, out, vads, progress)
            family.privileged_scis_jobs(preset, overrides, world, out, privileged_plain, progress)
    runs = {"VAD": _seed_runs(vads), "CausalVAD": _seed_runs(causal_jobs)}
    control = {method: [(seed, job.run) for seed, job in items] for method, items in control_jobs.items()}
    runs[controls.ORACLE] = control.pop(controls.ORACLE)
    control[family.INTERVENTIONAL] = _seed_runs(interventional_jobs)
    privileged = {name: _seed_runs(items) for name, items in privileged_jobs.items()}
    trained = {**runs, **control, **privileged}
    # trained beside the scoring of everything else, in this order: first one that needs no
    # dictionary (this process builds them meanwhile), the least scoring last
    later = (family.INTERVENTIONAL, "CausalVAD", family.PRIVILEGED_INTERVENTIONAL, family.PRIVILEGED_SCIS)

    sources: dict[str, list[tuple[int, object]]] = {m: list(r) for m, r in {**runs, **control}.items()}
    for method, name in BASELINES.items():
        sources[method] = [(seed, name) for seed in range(seeds)]

    specs = {m: [(s, str(src)) for s, src in srcs] for m, srcs in sources.items()}  # what drive --checkpoint takes
    drive_specs = {**specs, "Expert": [(0, "expert")]}
    routes = CLOSED_LOOP_ROUTES[preset][full]

    def closed_loop_stage(planners: dict, paired: bool = True) -> dict:  # cached per (planner, seed) in OUT/drive/

        return closed_loop_tables(out, world, planners, routes=routes, seeds=seeds, progress=progress,
                                  reference="VAD" if paired else None)

    def score(method: str, pairs: Path, between) -> None:  # one planner's cached files: tables, audit, closed loop
        if method in sources:
            between()
            _planning_tables(evaluator, {method: sources[method]}, {method: runs[method]} if method in runs else {})
        if method in trained:
            between()
            controls.audit_stage(out, world, pairs, {method: trained[method]}, seeds, progress)
        if (closed_loop or full) and method in drive_specs:
            between()
            closed_loop_stage({method: drive_specs[method]}, paired=False)  # the cache only

    def scored_meanwhile(lane) -> None:  # every planner but the `later` ones, then each of those once trained
        pairs = controls.pairs_stage(world, out / "pairs", preset, progress)
        for method in dict.fromkeys([*BASELINES, *sources, *trained, *drive_specs]):  # the baselines' tables fit the ego-MLP the audits read
            if method not in later:
                score(method, pairs, lane.between)
        for method in later:
            if lane.wait_for([run for _, run in trained[method]]):
                score(method, pairs, lane.between)

    train_beside([job for name in later for job in {**privileged_jobs, "CausalVAD": causal_jobs,
                                                      family.INTERVENTIONAL: interventional_jobs}[name]],
                 jobs, threads, scored_meanwhile, progress, log=_log, prepare=build_dictionaries)

    _log("evaluating", progress)
    tables = _planning_tables(evaluator, sources, runs)
    tables["cost"] = _cost_table(base_cfg, evaluator, runs)
    for method in runs:  # the paper's main table carries FPS beside L2 and collision
        tables["main"][method]["FPS"] = tables["cost"][method]["FPS"]
    if full:
        _log("ablations (--full)", progress)
        tables.update(ablations(base_cfg, world, out, evaluator, runs, train_jobs, progress))

    _log("the causal audit: paired interventions, event metrics, reliance", progress)
    extra = _audit_tables(out, world, oracle_world, preset, {**runs, **control}, privileged, seeds, progress)
    cross_runs: dict = {}
    if full:  # the cross-paradigm table (issue 14): SparseDrive and SparseDrive-I, each + SCIS, beside VAD and CausalVAD
        _log(f"cross-paradigm (--full): SparseDrive and SparseDrive-I ({sparse_i_stages} stages), each + SCIS", progress)
        tables["cross_paradigm"], cross_runs = cross_paradigm_stage(
            preset, overrides, world, out, evaluator, runs, seeds, train_jobs, dictionary_stage,
            plan_stages=sparse_i_stages, progress=progress)
        cross_runs = {row: r for row, r in cross_runs.items() if row not in VAD_METHODS}  # the new runs only
    if closed_loop or full:
        _log("closed loop: DS/SR, PDMS, inertia and the zero-shot PDMS of every planner", progress)
        extra["closed_loop"] = closed_loop_stage(drive_specs)
    if full:
        extra["highway"] = _highway_stage(out, world, preset, specs, progress)

    means, stds = _split_std(tables)
    meta = {"preset": preset, "seeds": seeds, "protocol": "stp3", "collision": "grid", "eval_split": "val",
            "machine": f"{platform.machine()}, {torch.get_num_threads()} threads", "torch": torch.__version__,
            "wall_seconds": time.perf_counter() - started, "full": full, "closed_loop": closed_loop or full,
            "checkpoint": "last.pt (final)", "checkpoints": _scored_checkpoints(out, {**runs, **control, **privileged, **cross_runs})}
    write_json(out / "tables.json", {**means, **extra, "std": stds, "meta": meta}, indent=1)

    figures = write_figures(out, world, runs, progress=progress)
    from causalvad.audit.figure import audit_figure  # heavy: Pillow, matplotlib

    figures["Causal audit: each planner against VAD, per cause (95 % intervals)"] = audit_figure(extra["audit"], out / "figures" / "audit.png")
    report = write_report(out, {**means, **extra}, stds, meta, figures)
    _log(f"done in {meta['wall_seconds'] / 60:.1f} min", progress)
    return report


def _scored_checkpoints(out: Path, runs: dict) -> dict:
    """{method: [{seed, file, chosen, step, ...}]}: the checkpoint of every trained run the tables
    and the audit score (each its final last.pt)."""
    result = {}
    for method, srcs in runs.items():
        for seed, run in srcs:
            record = describe_checkpoint(load_checkpoint(final_checkpoint(run)))
            try:
                record["file"] = str(Path(record["file"]).relative_to(out))
            except ValueError:
                pass
            result.setdefault(method, []).append({"seed": seed, **record})
    return result


def _audit_tables(out: Path, world: Path, oracle_world: Path, preset: str, runs: dict, privileged: dict, seeds: int,
                  progress: bool) -> dict:
    """tables.json's audit blocks: the comparison against VAD, whether the testbed bites, the
    verdict on each paper claim, each family's bite against its two controls (``privileged``: the
    privileged family's runs) and both worlds' statistics side by side."""
    pairs = controls.pairs_stage(world, out / "pairs", preset, progress)
    audits = controls.audit_stage(out, world, pairs, runs, seeds, progress)
    privileged_audits = controls.audit_stage(out, world, pairs, privileged, seeds, progress)
    comparison = compare_audits(audits, reference="VAD")
    return {"audit": comparison, "testbed": testbed_bites(comparison, control=controls.ORACLE),
            "verdicts": claim_verdicts(comparison),
            "family": family.family_tables({**audits, **privileged_audits}, heuristics=controls.HEURISTICS),
            "world_compare": compare_world_stats(world, oracle_world)}


def _highway_stage(out: Path, world: Path, preset: str, specs: dict, progress: bool) -> dict:
    """The zero-shot table in highway-env (``--full``; the [highway] extra), cached in OUT/highway."""
    path = out / "highway" / "HIGHWAY.json"
    if path.exists():
        return json.loads(path.read_text())
    try:
        from causalvad.sim.highway.table import highway_table  # heavy: scipy, shapely
    except ImportError as e:
        return {"skipped": f"highway-env is not installed (the [highway] extra): {e}"}
    episodes, envs = HIGHWAY_EPISODES[preset]
    _log(f"zero-shot in highway-env: {episodes} episode(s) in each of {', '.join(envs)}", progress)
    return highway_table({**specs, "IDM/MOBIL (highway-env)": [(0, "expert")]}, episodes, path, data_dir=world, envs=envs)


def _upstream_cell(results: list[dict]) -> dict:
    pick = {
        "NDS": lambda r: r["detection"]["NDS"], "mAP": lambda r: r["detection"]["mAP"],
        "map_mAP": lambda r: r["map"]["mAP"], "minADE": lambda r: r["motion"]["minADE"],
        "minFDE": lambda r: r["motion"]["minFDE"], "MR": lambda r: r["motion"]["MR"],
    }
    return {name: _mean_std([f(r) for r in results]) for name, f in pick.items()}


def _cost_table(cfg, evaluator: _Evaluator, runs: dict) -> dict:
    from causalvad.engine.profile import dummy_inputs, latency_ms, parameter_counter  # heavy: scipy

    cost = {}
    inputs = dummy_inputs(cfg)
    for method, srcs in runs.items():
        model = evaluator._model(srcs[0][1])
        count = parameter_counter(evaluator.configs[srcs[0][1]])  # VAD's stages or SparseDrive's
        latency = latency_ms(model, inputs, repeats=20)
        cost[method] = {"parameters_M": (count(model)["total"] / 1e6, 0.0),
                        "latency_ms": (latency, 0.0), "FPS": (1000.0 / latency, 0.0)}
    return cost
