"""``run_audit``: one planner on one world (and its paired interventions), AUDIT.json + AUDIT.npz.

What is scored:
  events    on val and every counterfactual suite present (or ``splits``): brake recall,
            false-brake rate, balanced event score, key-frame L2, L2 (``events.py``), also per
            group of every ``by`` key (``eval.grouping.group_indices``);
  pairs     with a pairs folder, per intervention: response error and ratio (causal) or
            spurious sensitivity (``responses.py``);
  reliance  on ``reliance_split`` (val): site swaps and zeroing for a model, the ego velocity
            set to 0 for every planner but the expert (``reliance.py``).
Every number carries its frame / pair count and a bootstrap interval over frames / pairs
(``eval/bootstrap.py``).

AUDIT.json (written atomically, strict JSON: NaN written as null with a reason beside it):
  format, planner {spec, kind, checkpoint_file, sha256, step, ...}, data, pairs_dir, limit, by, config,
  world_fingerprint, world_splits (of data), pairs_check, pairs_fingerprint (``world/pairs_world.py``),
  events {SPLIT: {num_frames, METRIC: {value, ci: [lo, hi], frames, replicates}, by: {KEY: {GROUP: {...}}}}},
  pairs {NAME: {kind, num_pairs, METRIC: {...}}}, reliance {split, KIND: {...}} or {split, skipped: reason},
  mediation {skipped: reason} (a file-only planner: ``audit.files``; a model's mediation is `agent-use --pairs`),
  arrays (the sibling .npz with every per-frame / per-pair array, ``estimands.py``), arrays_sha256.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.atomic import atomic_path
from causalvad.audit.estimands import metric_data, metric_ids
from causalvad.audit.events import EventConfig, event_arrays
from causalvad.audit.files import FILE_ONLY_REASON, FilePlanner
from causalvad.audit.files import KIND as FILE_KIND
from causalvad.audit.responses import MIN_EXPERT_RESPONSE_M, pair_arrays, response_ratio
from causalvad.data.arms_apart import open_pair_split
from causalvad.data.fingerprint import world_record
from causalvad.data.store import frame_count, list_splits, open_store
from causalvad.engine.pair_mix import check_pairs_apart
from causalvad.eval.bootstrap import DEFAULT_CONFIDENCE, DEFAULT_REPLICATES, interval
from causalvad.eval.grouping import group_indices
from causalvad.hashing import sha256_of_file
from causalvad.jsonfile import read_json, write_json

FORMAT = "causalvad-audit/1"
DEFAULT_SPLITS = ("val", "cf_empty_intersection", "cf_midblock_brake", "cf_jaywalk", "cf_cones_alone", "cf_cut_in")


@dataclass(frozen=True)
class AuditConfig:
    decel_threshold: float = 1.0                        # m/s (the world's)
    accel_eps: float = 0.5                              # m/s^2
    min_expert_response: float = MIN_EXPERT_RESPONSE_M  # m: pairs below it have no response ratio
    bootstrap: int = DEFAULT_REPLICATES                 # replicates per interval
    confidence: float = DEFAULT_CONFIDENCE
    seed: int = 0                                       # bootstrap, derangement and ego-MLP seed
    reliance_split: str = "val"

    def __post_init__(self):
        checks = {"decel_threshold": (self.decel_threshold >= 0, "a number >= 0"),
                  "accel_eps": (self.accel_eps >= 0, "a number >= 0"),
                  "min_expert_response": (self.min_expert_response >= 0, "a number >= 0"),
                  "bootstrap": (self.bootstrap >= 1, "a count >= 1"), "confidence": (0 < self.confidence < 1, "0 < x < 1")}
        for name, (ok, expected) in checks.items():
            if not ok:
                raise ValueError(f"audit config field {name!r} is {getattr(self, name)!r}; expected {expected}")

    def events(self) -> EventConfig:
        return EventConfig(decel_threshold=self.decel_threshold, accel_eps=self.accel_eps)


@dataclass
class Audit:
    summary: dict                  # AUDIT.json
    arrays: dict                   # AUDIT.npz: name -> array (``estimands.py``)


# ---- scoring -------------------------------------------------------------------------------


def _speed(samples) -> np.ndarray:
    return np.array([float(np.linalg.norm(s.ego_status[0:2])) for s in samples])


def _in_store_order(predictions: dict, samples: list, where: str) -> np.ndarray:
    """The plans (N, 6, 2) of ``samples`` (store order); every planner here predicts in store order."""
    tokens = [str(t) for t in predictions["token"]]
    if tokens != [s.token for s in samples]:
        raise ValueError(f"{where}: predictions are not in store order ({len(tokens)} for {len(samples)} samples)")
    return np.asarray(predictions["plan"], dtype=np.float64)


def _event_block(split: str, samples: list, plans: np.ndarray, by: tuple, cfg: AuditConfig) -> dict:
    ev = event_arrays(plans, np.stack([s.ego_future for s in samples]), _speed(samples),
                      np.stack([s.ego_future_mask for s in samples]), cfg.events())
    arrays = {f"events/{split}/token": np.array([s.token for s in samples], dtype=np.str_)}
    arrays.update({f"events/{split}/{k}": v for k, v in ev.items()})
    for key in by:
        labels = np.full(len(samples), "", dtype=object)
        for name, idx in group_indices(samples, key).items():
            labels[idx] = name
        arrays[f"events/{split}/by/{key}"] = labels.astype(np.str_)
    return arrays


def _pair_block(planner, pairs_dir, intervention, limit: int, cfg: AuditConfig, progress: bool) -> dict:
    from causalvad.world.pairs_store import pair_index, prefix_for_pairs  # heavy: scipy, shapely

    store = open_pair_split(pairs_dir, intervention.name)
    where = Path(pairs_dir) / intervention.name
    samples = [store[i] for i in range(len(store))]
    ids, fact, intv = pair_index(samples, where)
    prefix = prefix_for_pairs(samples, limit, where)
    keep = slice(0, min(limit, len(ids))) if limit > 0 else slice(None)
    ids, fact, intv = ids[keep], fact[keep], intv[keep]
    n = prefix or len(samples)
    plans = _in_store_order(planner.predict(store, limit=prefix, progress=progress), samples[:n], str(where))
    expert = np.stack([s.ego_future for s in samples]).astype(np.float64)
    pa = pair_arrays(plans[fact], plans[intv], expert[fact], expert[intv])
    head = f"pairs/{intervention.name}"
    out = {f"{head}/kind": np.array(intervention.kind), f"{head}/pair_id": ids}
    out.update({f"{head}/{k}": v for k, v in pa.items()})
    out[f"{head}/response_ratio"] = response_ratio(pa, cfg.min_expert_response)
    return out


def _reliance_block(planner, store, samples, cfg: AuditConfig, limit: int, progress: bool) -> tuple[dict, dict, np.ndarray | None]:
    """(arrays, notes, clean plans or None). A model's clean plans come from its recording pass."""
    from causalvad.audit.reliance import displacement, scene_derangement, site_reliance  # heavy: torch

    notes: dict = {"split": cfg.reliance_split}
    arrays = {"reliance/token": np.array([s.token for s in samples], dtype=np.str_)}
    if planner.kind == "expert":
        return {}, {**notes, "skipped": "the expert does not read its inputs"}, None
    if planner.kind == FILE_KIND:
        return {}, {**notes, "skipped": FILE_ONLY_REASON}, None
    clean = None
    if planner.has_sites:
        try:
            perm = scene_derangement([s.scene for s in samples], seed=cfg.seed)
        except ValueError as e:
            notes["swaps_skipped"] = str(e)
            perm = None
        result = site_reliance(planner.model, store, perm, limit=limit, progress=progress)
        clean = _in_store_order(result["predictions"], samples, f"split {cfg.reliance_split}")
        arrays.update({f"reliance/{k}": v for k, v in result["displacement"].items()})
        notes["num_scenes"] = len({s.scene for s in samples})
    else:
        notes["sites"] = f"n/a: {planner.spec} has no intervention sites"
    if clean is None:
        clean = _in_store_order(planner.predict(store, limit=limit, progress=progress), samples, cfg.reliance_split)
    zeroed = _in_store_order(planner.predict(store, limit=limit, perturb={"factor": 0.0}, progress=progress), samples, cfg.reliance_split)
    arrays["reliance/ego_velocity_zero"] = displacement(clean, zeroed)
    return arrays, notes, clean


def audit_splits(data_dir, splits=None) -> list[str]:
    """``splits``, each checked to exist, or val and every counterfactual suite the world has."""
    root = Path(data_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"--data {root}: no such store folder")
    have = list_splits(root)
    if splits:
        missing = [s for s in splits if s not in have]
        if missing:
            raise ValueError(f"--splits: store {root} has no split {missing[0]!r} (splits there: {', '.join(have) or 'none'})")
        return list(splits)
    found = [s for s in DEFAULT_SPLITS if s in have]
    if not found:
        raise ValueError(f"--data {root}: none of {', '.join(DEFAULT_SPLITS)} is there (splits there: {', '.join(have) or 'none'})")
    return found


def collect_arrays(planner, data_dir, pairs_dir=None, splits=None, by=(), limit: int = 0, cfg: AuditConfig = AuditConfig(),
                   progress: bool = True) -> tuple[dict, dict]:
    """(arrays, reliance notes) of one planner: every per-frame / per-pair array of the audit."""
    from causalvad.world.pairs_store import list_interventions  # heavy: scipy, shapely

    splits = audit_splits(data_dir, splits)
    interventions = list_interventions(pairs_dir) if pairs_dir is not None else []
    arrays, notes = {}, {}
    for split in tqdm(splits, desc=f"audit {planner.spec} splits", disable=not progress):
        store = open_store(data_dir, split)
        n = frame_count(store, limit)
        samples = [store[i] for i in range(n)]
        plans = None
        if split == cfg.reliance_split:
            rel, notes, plans = _reliance_block(planner, store, samples, cfg, limit, progress)
            arrays.update(rel)
        if plans is None:
            plans = _in_store_order(planner.predict(store, limit=limit, progress=progress), samples, f"split {split}")
        arrays.update(_event_block(split, samples, plans, tuple(by), cfg))
    if splits and cfg.reliance_split not in splits:
        notes = {"split": cfg.reliance_split, "skipped": f"split {cfg.reliance_split!r} is not among the audited splits"}
    for intervention in tqdm(interventions, desc=f"audit {planner.spec} pairs", disable=not progress):
        arrays.update(_pair_block(planner, pairs_dir, intervention, limit, cfg, progress))
    return arrays, notes


# ---- summary -------------------------------------------------------------------------------


def _entry(data, cfg: AuditConfig) -> dict:
    est = interval(data.estimand(), n_boot=cfg.bootstrap, seed=cfg.seed, confidence=cfg.confidence)
    return {"value": est["value"], "ci": est["ci"], "frames": data.frames(), "replicates": est["replicates"]}


def summarize(arrays: dict, cfg: AuditConfig, by=()) -> dict:
    """The events / pairs / reliance blocks of AUDIT.json from an audit's arrays."""
    out: dict = {"events": {}, "pairs": {}, "reliance": {}}
    for mid in metric_ids(arrays):
        head, *middle, metric = mid.split("/")
        data = metric_data(arrays, mid)
        if head == "events":
            block = out["events"].setdefault(middle[0], {"num_frames": len(data.keys)})
            block[metric] = _entry(data, cfg)
            for key in by:
                labels = arrays[f"events/{middle[0]}/by/{key}"]
                for group in dict.fromkeys(labels.tolist()):
                    cell = block.setdefault("by", {}).setdefault(key, {}).setdefault(group, {"num_frames": int((labels == group).sum())})
                    cell[metric] = _entry(data.select(labels == group), cfg)
        elif head == "pairs":
            block = out["pairs"].setdefault(middle[0], {"kind": str(arrays[f"pairs/{middle[0]}/kind"]), "num_pairs": len(data.keys)})
            block[metric] = _entry(data, cfg)
        else:
            out["reliance"][metric] = _entry(data, cfg)
    for block in out["events"].values():
        if "by" in block:
            block["by"] = block.pop("by")  # after the overall metrics, for a reader of the JSON
    return out


def run_audit(checkpoint: str | None, data_dir, pairs_dir=None, splits=None, by=(), limit: int = 0,
              cfg: AuditConfig = AuditConfig(), device: str = "cpu", progress: bool = True, predictions=None) -> Audit:
    """Score ``checkpoint`` (run folder, .pt, constant-velocity, ego-mlp, expert) on ``data_dir``, or,
    with ``predictions`` instead, the planner whose predictions files that folder holds (``audit.files``:
    no reliance, no mediation; AUDIT.json says why)."""
    from causalvad.eval.planners import load_planner  # heavy: torch

    if (checkpoint is None) == (predictions is None):
        raise ValueError("give exactly one of --checkpoint (a run, or a baseline) and --predictions (a folder of predictions files)")
    if pairs_dir is not None and not Path(pairs_dir).is_dir():
        raise FileNotFoundError(f"--pairs {pairs_dir}: no such folder; expected the output of `causalvad interventions`")
    world = {**world_record(data_dir), "pairs_check": None}
    if pairs_dir is not None:
        from causalvad.world.pairs_world import check_pairs_world, pairs_record  # heavy: scipy, shapely

        world.update(pairs_check=check_pairs_world(pairs_dir, data_dir), **pairs_record(pairs_dir))
    if predictions is not None:
        from causalvad.world.pairs_store import list_interventions  # heavy: scipy, shapely

        planner = FilePlanner(predictions, pairs_dir)
        names = [i.name for i in list_interventions(pairs_dir)] if pairs_dir is not None else []
        planner.check_files(data_dir, audit_splits(data_dir, splits), names)
    else:
        planner = load_planner(checkpoint, data_dir, device=device, seed=cfg.seed)
    if pairs_dir is not None and planner.record.get("train_pairs"):
        # an interventional control is never scored on pairs that share its training pairs' seed or scenes
        check_pairs_apart(planner.record["train_pairs"]["pairs_dir"], pairs_dir)
    arrays, notes = collect_arrays(planner, data_dir, pairs_dir, splits, by, limit, cfg, progress)
    summary = {"format": FORMAT, "planner": {"spec": planner.spec, "kind": planner.kind, **planner.record},
               "data": str(data_dir), "pairs_dir": None if pairs_dir is None else str(pairs_dir), "limit": limit,
               "by": list(by), "config": asdict(cfg), **world, **summarize(arrays, cfg, by)}
    summary["reliance"] = {**notes, **summary["reliance"]}
    if planner.kind == FILE_KIND:
        summary["mediation"] = {"skipped": FILE_ONLY_REASON}
    return Audit(summary, arrays)


# ---- files ---------------------------------------------------------------------------------


def save_audit(path, audit: Audit) -> Path:
    """Write PATH (AUDIT.json) and its sibling PATH.npz, both atomically; returns the .npz path."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"--out {path} is a folder; expected a file name such as {path / 'AUDIT.json'}")
    npz = path.with_suffix(".npz")
    with atomic_path(npz, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **audit.arrays)
    summary = {**audit.summary, "arrays": npz.name, "arrays_sha256": sha256_of_file(npz)}
    try:
        write_json(path, summary, indent=1)
    except BaseException:  # AUDIT.json could not be written: no arrays without the file that names them
        npz.unlink(missing_ok=True)
        raise
    audit.summary = summary
    return npz


def load_audit(path) -> Audit:
    """Read AUDIT.json and the arrays it names; errors name the file and field."""
    path = Path(path)
    summary = read_json(path, "AUDIT.json", "causalvad audit --out")
    if not isinstance(summary, dict) or summary.get("format") != FORMAT:
        got = summary.get("format") if isinstance(summary, dict) else type(summary).__name__
        raise ValueError(f"audit {path}: field 'format' is {got!r}, expected {FORMAT!r}")
    npz = path.parent / str(summary.get("arrays"))
    if not npz.exists():
        raise FileNotFoundError(f"audit {path}: its field 'arrays' names {npz}, which does not exist")
    if summary.get("arrays_sha256") and sha256_of_file(npz) != summary["arrays_sha256"]:
        raise ValueError(f"audit {path}: {npz} does not match field 'arrays_sha256' (written by another audit?)")
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return Audit(summary, arrays)
