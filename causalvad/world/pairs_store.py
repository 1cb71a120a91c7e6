"""The pairs folder, written and read: one store split per intervention, sharded and resumable,
and ``PAIRS/pairs.json`` (kinds, kept pairs, attempts, drops by reason, expert responses).

What a pair is, how it is drawn and checked: ``causalvad.world.pairs``. Layout::

    PAIRS/
      pairs.json              generator, seed, world_config, config, world_fingerprint and world_splits
                              (the world store drawn from), pairs_fingerprint, interventions: {name: {kind,
                              pairs, attempts, dropped, base_redraws, floor_m | tolerance_m,
                              onset_lead_s, expert_response_m: {mean, min, max}}}
      jaywalker/              a store split (``StoreWriter``): manifest.json, shard-00000.npz, ...
        stats-00000.json      the attempts and drops of shard 0 (with its sha256)

A shard counts as finished when it verifies against the manifest and its stats file names its
sha256; a re-run skips finished shards and rewrites the others (byte-identically).

Reading (``list_interventions``, ``pair_index``, ``prefix_for_pairs``): without pairs.json the
splits are found with ``list_splits`` and each kind is read from the samples' context. Every
sample's ``context`` carries ``pair_id`` (int), ``arm`` ("factual" | "intervened"),
``intervention`` (str), ``intervention_kind`` and ``expert_response`` (m). Both arms of a pair
share the ego pose, history and status, so their plans live in the same ego frame and can be
subtracted.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.config import ConfigError, from_dict, to_dict
from causalvad.data.fingerprint import world_fingerprint, world_record
from causalvad.data.store import StoreError, StoreWriter, list_splits, open_store
from causalvad.jsonfile import write_json
from causalvad.threads import default_threads
from causalvad.world.config import LATER_FIELDS, WorldConfig
from causalvad.world.interventions import INTERVENTIONS
from causalvad.world.pairs import GENERATOR, PairsConfig, check_interventions, generate_shard


def read_world_config(data) -> WorldConfig:
    """The WorldConfig recorded in ``data``/train/manifest.json (``meta.config``)."""
    root = Path(data)
    manifest = root / "train" / "manifest.json"
    if not root.is_dir():
        raise StoreError(f"--data {root}: no such folder; expected a world store (`causalvad generate --out {root}`)")
    if not manifest.is_file():
        raise StoreError(f"--data {root} is not a world store: {manifest} does not exist "
                         f"(generate one with `causalvad generate --out {root} --splits train`)")
    try:
        meta = json.loads(manifest.read_text()).get("meta")
    except (json.JSONDecodeError, AttributeError) as e:
        raise StoreError(f"{manifest} is not a store manifest (a JSON object): {e}") from None
    generator = meta.get("generator") if isinstance(meta, dict) else None
    if not str(generator).startswith("causalvad.world/"):
        raise StoreError(f"{manifest}: field 'meta.generator' is {generator!r}; expected a Causal Driving World store "
                         "('causalvad.world/1'), not a converted or hand-made one")
    if not isinstance(meta.get("config"), dict):
        raise StoreError(f"{manifest}: field 'meta.config' is {meta.get('config')!r}; expected the world config")
    try:
        return from_dict(WorldConfig, {**LATER_FIELDS, **meta["config"]}).validate()
    except ConfigError as e:
        raise ConfigError(f"{manifest}: field 'meta.config': {e}") from None



def _work(args):
    cfg, pcfg, name, shard, n = args
    return name, shard, generate_shard(cfg, pcfg, name, shard, n)


# --- the stores and pairs.json ----------------------------------------------------------------

def _stats_path(split_dir: Path, shard: int) -> Path:
    return split_dir / f"stats-{shard:05d}.json"


def _shard_done(writer, shard: int) -> bool:
    """The shard verifies against the manifest and its stats file belongs to it."""
    path = _stats_path(writer.split_dir, shard)
    if not writer.has_shard(shard) or not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("sha256") == writer.shards[shard]["sha256"]
    except (json.JSONDecodeError, AttributeError):
        return False


def generate_pairs(data, out, pcfg: PairsConfig, interventions=None, workers: int | None = None, progress: bool = True) -> dict:
    """Write the pairs of ``interventions`` (default: all) for the world at ``data`` into ``out``;
    returns the pairs.json summary. Finished shards on disk are kept (resume)."""
    names = check_interventions(interventions)
    cfg = read_world_config(data)
    pcfg.validate(cfg)
    out = Path(out)
    if out.resolve() == Path(data).resolve():
        raise StoreError(f"--out {out} is the world store itself; write the pairs to their own folder")
    if out.is_file():
        raise StoreError(f"--out {out} is a file; expected a folder for the pair stores")
    counts = [min(pcfg.pairs_per_shard, pcfg.pairs - start) for start in range(0, pcfg.pairs, pcfg.pairs_per_shard)]
    writers, jobs = {}, []
    for name in names:
        meta = {"generator": GENERATOR, "intervention": name, "kind": INTERVENTIONS[name].kind, "seed": pcfg.seed,
                "world_config": to_dict(cfg), "config": to_dict(pcfg)}
        writers[name] = StoreWriter(out, name, meta, num_shards=len(counts))
        jobs += [(cfg, pcfg, name, i, n) for i, n in enumerate(counts) if not _shard_done(writers[name], i)]
    workers = workers or default_threads()  # OMP_NUM_THREADS when set, else the cores this process may use
    bar = None
    if progress:
        bar = tqdm(total=sum(job[-1] for job in jobs), unit="pair", desc="interventions")
    try:
        if workers <= 1 or len(jobs) <= 1:
            results = map(_work, jobs)
            _write_results(results, writers, bar)
        else:
            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
            with ctx.Pool(workers) as pool:
                _write_results(pool.imap_unordered(_work, jobs), writers, bar)
    finally:
        if bar is not None:
            bar.close()
    summary = {**_summary(out, cfg, pcfg, writers), **world_record(data), "pairs_fingerprint": None}
    summary["pairs_fingerprint"] = world_fingerprint(out)  # after every split is finished
    write_json(out / "pairs.json", summary, indent=1, sort_keys=False)
    return summary


def _write_results(results, writers, bar) -> None:
    for name, shard, (samples, stats) in results:
        writer = writers[name]
        writer.write_shard(shard, samples)
        stats = {"shard": shard, "sha256": writer.shards[shard]["sha256"], **stats}
        write_json(_stats_path(writer.split_dir, shard), stats, indent=1)
        if bar is not None:
            bar.update(stats["kept"])


def _summary(out: Path, cfg: WorldConfig, pcfg: PairsConfig, writers: dict) -> dict:
    """pairs.json: this run's interventions merged into an existing index of the same world and config."""
    previous = {}
    index = out / "pairs.json"
    if index.is_file():
        try:
            old = json.loads(index.read_text())
            if old.get("world_config") == to_dict(cfg) and old.get("config") == to_dict(pcfg) and old.get("generator") == GENERATOR:
                previous = old.get("interventions", {})
        except (json.JSONDecodeError, AttributeError):
            previous = {}
    table = dict(previous)
    for name, writer in writers.items():
        writer.finish()
        stats = [json.loads(_stats_path(writer.split_dir, i).read_text()) for i in range(writer.num_shards)]
        dropped: dict = {}
        for s in stats:
            for reason, n in s["dropped"].items():
                dropped[reason] = dropped.get(reason, 0) + n
        responses = np.array([r for s in stats for r in s["responses"]])
        kind = INTERVENTIONS[name].kind
        table[name] = {
            "kind": kind, "pairs": int(sum(s["kept"] for s in stats)), "attempts": int(sum(s["attempts"] for s in stats)),
            "dropped": dict(sorted(dropped.items())), "base_redraws": int(sum(s["base_redraws"] for s in stats)),
            "floor_m" if kind == "causal" else "tolerance_m": pcfg.response_floor if kind == "causal" else pcfg.spurious_tolerance,
            "onset_lead_s": pcfg.onset_lead_s,
            "expert_response_m": {"mean": float(responses.mean()), "min": float(responses.min()), "max": float(responses.max())},
        }
    order = [n for n in INTERVENTIONS if n in table]
    return {"generator": GENERATOR, "seed": pcfg.seed, "world_config": to_dict(cfg), "config": to_dict(pcfg),
            "interventions": {n: table[n] for n in order}}


def format_pairs_table(summary: dict) -> str:
    lines = [f"{'intervention':<22}{'kind':<10}{'pairs':>6}{'attempts':>10}{'response m (mean)':>19}  dropped"]
    for name, e in summary["interventions"].items():
        drops = ", ".join(f"{r} {n}" for r, n in e["dropped"].items()) or "-"
        lines.append(f"{name:<22}{e['kind']:<10}{e['pairs']:>6}{e['attempts']:>10}{e['expert_response_m']['mean']:>19.3f}  {drops}")
    return "\n".join(lines)


# ---- reading a pairs folder -------------------------------------------------------------

KINDS = ("causal", "spurious")
ARMS = ("factual", "intervened")


@dataclass(frozen=True)
class Intervention:
    name: str
    kind: str  # "causal" | "spurious"


def _fail(path, message: str):
    raise ValueError(f"{path}: {message}")


def list_interventions(pairs_dir) -> list[Intervention]:
    """The interventions of ``pairs_dir`` in pairs.json order (else split order)."""
    root = Path(pairs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"--pairs {root}: no such folder; expected the output of `causalvad interventions`")
    index = root / "pairs.json"
    if not index.exists() and (root / "train" / "manifest.json").exists():
        raise ValueError(f"--pairs {root} is a world store (it holds a train split), not a pairs folder; write one "
                         f"with `causalvad interventions --data {root} --out PAIRS`")
    if not index.exists():
        splits = list_splits(root)
        if not splits:
            raise FileNotFoundError(f"--pairs {root}: neither pairs.json nor any store split is there")
        return [Intervention(name, _kind_from_samples(root, name)) for name in splits]
    try:
        table = json.loads(index.read_text()).get("interventions")
    except (json.JSONDecodeError, AttributeError) as e:
        _fail(index, f"not a JSON object with an 'interventions' field ({e})")
    if not isinstance(table, dict) or not table:
        _fail(index, f"field 'interventions' is {table!r}; expected a non-empty {{name: {{kind, pairs}}}} object")
    out = []
    for name, entry in table.items():
        kind = entry.get("kind") if isinstance(entry, dict) else None
        if kind not in KINDS:
            _fail(index, f"field 'interventions.{name}.kind' is {kind!r}; expected one of {KINDS}")
        if not (root / name).is_dir():
            _fail(index, f"intervention {name!r} is listed but {root / name} does not exist")
        out.append(Intervention(name, kind))
    return out


def _kind_from_samples(root: Path, split: str) -> str:
    store = open_store(root, split)
    kind = (store[0].context or {}).get("intervention_kind") if len(store) else None
    if kind not in KINDS:
        _fail(root / split, f"context field 'intervention_kind' of the first sample is {kind!r}; expected one of {KINDS}")
    return kind


def pair_index(samples: list, where) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pair_ids (P,), factual index (P,), intervened index (P,)) into ``samples``, pairs in the
    order their first arm appears. Pairs missing an arm are an error naming the pair."""
    arms: dict[int, dict[str, int]] = {}
    for i, s in enumerate(samples):
        ctx = s.context or {}
        if "pair_id" not in ctx or ctx.get("arm") not in ARMS:
            _fail(where, f"sample {s.token!r}: context fields 'pair_id'/'arm' are {ctx.get('pair_id')!r}/{ctx.get('arm')!r}; "
                         f"expected an int and one of {ARMS}")
        pid, arm = int(ctx["pair_id"]), ctx["arm"]
        if arm in arms.setdefault(pid, {}):
            _fail(where, f"pair_id {pid} has two {arm!r} samples ({samples[arms[pid][arm]].token!r}, {s.token!r})")
        arms[pid][arm] = i
    broken = [pid for pid, a in arms.items() if len(a) != 2]
    if broken:
        _fail(where, f"{len(broken)} pair(s) lack an arm (first: pair_id {broken[0]} has only {list(arms[broken[0]])})")
    ids = np.array(list(arms), dtype=np.int64)
    return ids, np.array([arms[p]["factual"] for p in arms], np.int64), np.array([arms[p]["intervened"] for p in arms], np.int64)


def prefix_for_pairs(samples: list, limit_pairs: int, where) -> int:
    """How many leading samples hold both arms of the first ``limit_pairs`` pairs (0 = all).
    With arms stored next to each other that is 2 x limit_pairs; with all factual arms first
    it is most of the split, which is slower but still right."""
    if limit_pairs <= 0:
        return 0
    ids, fact, intv = pair_index(samples, where)
    keep = slice(0, min(limit_pairs, len(ids)))
    return int(max(fact[keep].max(), intv[keep].max()) + 1) if len(ids) else 0

