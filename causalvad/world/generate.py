"""Generate the Causal Driving World into a store: splits of scenes, sharded, resumable.

A shard's content depends only on (config, split, shard index): shard i of a split draws its
scenes from ``SeedSequence([seed, split number, i, scene number, attempt])``, so the same seed
gives byte-identical shard files, shards can be made in any order by any number of processes,
and an interrupted generation resumes by skipping the shards the store already verifies.
Scenes never straddle shards (nor splits), the last scene of a shard is cut to fit its count.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.config import ConfigError, to_dict
from causalvad.data.store import StoreError, StoreWriter
from causalvad.threads import default_threads
from causalvad.world.config import LATER_FIELDS, SPLITS, TRAIN_SPLITS, WorldConfig, check_split
from causalvad.world.latents import draw_latents
from causalvad.world.oracle import oracle_latents

GENERATOR = "causalvad.world/1"


def shard_counts(cfg: WorldConfig, split: str) -> list[int]:
    """Samples per shard of ``split``."""
    total = cfg.count(split)
    per = cfg.samples_per_shard
    return [min(per, total - start) for start in range(0, total, per)]


def generate_shard(cfg: WorldConfig, split: str, shard: int, num_samples: int) -> list:
    """The ``num_samples`` DrivingSamples of shard ``shard`` of ``split`` (the oracle world's
    latents for train/val when ``cfg.decorrelated``, see ``causalvad.world.oracle``; a share
    ``cfg.onset_share`` of train/val scenes are onset scenes, see ``causalvad.world.onset``)."""
    from causalvad.world.frames import build_frames  # heavy: scipy, shapely
    from causalvad.world.onset import onset_frames  # heavy: scipy, shapely
    from causalvad.world.oracle_exposure import exposure_scene  # heavy: scipy
    from causalvad.world.scenario import build_scene  # heavy: scipy
    from causalvad.world.simulate import SceneFailed, run_scene  # heavy: scipy, shapely

    oracle = bool(cfg.decorrelated) and split in TRAIN_SPLITS  # the suites keep their draws
    draw = oracle_latents if oracle else draw_latents
    lend = oracle and cfg.oracle_mode == "exposure"  # see causalvad.world.oracle_exposure.exposure_scene
    split_id = SPLITS.index(split)
    samples = []
    scene_no = 0
    while len(samples) < num_samples:
        if split in TRAIN_SPLITS and cfg.onset_share > 0:
            frames = onset_frames(cfg, split, shard, scene_no, f"{split}-{shard:05d}-{scene_no:04d}", num_samples - len(samples))
            if frames:
                if oracle:
                    for sample in frames:
                        sample.context["scene_decorrelated"] = True
                samples += frames
                scene_no += 1
                continue
        for attempt in range(cfg.max_scene_attempts):
            seq = np.random.SeedSequence([cfg.seed, split_id, shard, scene_no, attempt])
            draw_seq, sensor_seq = seq.spawn(2)
            rng = np.random.default_rng(draw_seq)
            num_frames = int(rng.integers(cfg.min_frames, cfg.max_frames + 1))
            if lend:  # the default scene's own cause agents on an independent map
                scene = exposure_scene(rng, cfg, split, num_frames)
            else:
                scene = build_scene(rng, cfg, draw(rng, cfg, split, num_frames))
            try:
                sim = run_scene(scene, cfg.collision_margin)
            except SceneFailed:
                continue
            name = f"{split}-{shard:05d}-{scene_no:04d}"
            take = min(num_frames, num_samples - len(samples))
            frames = build_frames(sim, cfg, split, scene_no, name, take, cfg.sensors, sensor_seq)
            if oracle:  # only then: the default world's context (and so its shard bytes) stays as it was
                for sample in frames:
                    sample.context["scene_decorrelated"] = True
            samples += frames
            break
        scene_no += 1
        if scene_no > 50 * max(1, num_samples):
            raise RuntimeError(f"split {split!r} shard {shard}: could not draw collision-free scenes")
    return samples


def _meta_config(cfg: WorldConfig) -> dict:
    """The config a manifest records. ``decorrelated`` only when true, and each of
    ``LATER_FIELDS`` only when it differs from its default or shapes the world (``oracle_mode``
    of a decorrelated world): stores written before the fields existed keep a matching meta,
    so they still resume and verify, and an oracle store of the first oracle never resumes
    into the second."""
    config = to_dict(cfg)
    if not config.get("decorrelated"):
        config.pop("decorrelated", None)
        config.pop("oracle_mode", None)
    for name, default in LATER_FIELDS.items():
        if name in config and config[name] == default and not (name == "oracle_mode" and config.get("decorrelated")):
            config.pop(name)
    return config


def _work(args):
    cfg, split, shard, n = args
    return split, shard, generate_shard(cfg, split, shard, n)


def generate_world(out_dir, cfg: WorldConfig, splits: list[str] | None = None, progress: bool = True,
                   workers: int | None = None) -> dict:
    """Write ``splits`` (default: all) of the world into the store at ``out_dir``.

    Returns {split: number of samples}. Finished shards already on disk are kept (resume).
    Raises ConfigError for an unknown split, a knob out of range or a split with zero samples,
    and StoreError when the folder cannot be written.
    """
    cfg.validate()
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ConfigError(f"world seed is {cfg.seed!r} (--seed / seed=); expected 0 or a positive integer")
    if Path(out_dir).is_file():
        raise StoreError(f"--out {out_dir} is a file; expected a store folder (one sub-folder per split)")
    if any((Path(out_dir) / name).exists() for name in ("last.pt", "log.jsonl")):
        raise StoreError(f"--out {out_dir} is a training run folder (it holds last.pt or log.jsonl); "
                         "write the world to its own folder, e.g. worlds/NAME")
    splits = list(splits) if splits else list(SPLITS)
    for split in splits:
        check_split(split)
        if cfg.count(split) <= 0:
            field = {"train": "num_train", "val": "num_val"}.get(split, "num_cf")
            raise ConfigError(f"split {split!r}: zero samples requested (set {field} > 0)")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise StoreError(f"cannot create store folder {out}: {e.strerror}") from None
    if not os.access(out, os.W_OK):
        raise StoreError(f"store folder {out} is not writable")
    writers, jobs = {}, []
    for split in splits:
        counts = shard_counts(cfg, split)
        meta = {"generator": GENERATOR, "seed": cfg.seed, "config": _meta_config(cfg)}
        writers[split] = StoreWriter(out, split, meta, num_shards=len(counts))
        jobs += [(cfg, split, i, n) for i, n in enumerate(counts) if not writers[split].has_shard(i)]
    total = sum(n for *_, n in jobs)
    workers = workers or default_threads()  # OMP_NUM_THREADS when set, else the cores this process may use
    bar = None
    if progress:
        bar = tqdm(total=total, unit="sample", desc="generate world")
    try:
        if workers <= 1 or len(jobs) <= 1:
            results = map(_work, jobs)
            for split, shard, samples in results:
                writers[split].write_shard(shard, samples)
                if bar is not None:
                    bar.update(len(samples))
        else:
            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
            with ctx.Pool(workers) as pool:
                for split, shard, samples in pool.imap_unordered(_work, jobs):
                    writers[split].write_shard(shard, samples)
                    if bar is not None:
                        bar.update(len(samples))
    finally:
        if bar is not None:
            bar.close()
    return {split: writers[split].finish()["num_samples"] for split in splits}
