"""The on-disk store: one folder per split, sharded array files and a manifest.

Layout::

    ROOT/
      SPLIT/
        manifest.json        format, package version, generator meta (config, seed), counts,
                             one {file, num_samples, bytes, sha256} entry per shard, complete flag
        shard-00000.npz      a zip of .npy arrays (see ``_pack``), written with fixed zip
        shard-00001.npz      timestamps so the same samples give byte-identical files

Writes are atomic (temp file + rename) and the manifest is rewritten after every shard, so an
interrupted generation resumes with its finished shards (``StoreWriter.has_shard``). Opening a
split checks every shard against the manifest and names the missing, truncated or altered one.
Loading never executes code: ``np.load(allow_pickle=False)``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tokenize
import zipfile
import zlib
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from causalvad import __version__
from causalvad.atomic import atomic_path
from causalvad.data.lazy_images import LAZY_IMAGE_INDEX, LazyImageStore
from causalvad.data.sample import DrivingSample
from causalvad.hashing import sha256_of_file
from causalvad.jsonfile import write_json

FORMAT = "causalvad-store/1"
_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
# Per-sample arrays of fixed shape, stacked along a new first axis.
_FIXED = ("ego_pose", "ego_history", "ego_future", "ego_future_mask", "ego_status", "can_bus")
# Per-sample arrays with a variable first axis, concatenated; counts in n_boxes / n_map.
_PER_BOX = ("boxes", "velocities", "labels", "agent_future", "agent_future_yaw", "agent_future_mask")
_PER_MAP = ("map_polylines", "map_labels")
_SENSORS = ("raster", "images", "intrinsics", "cam2ego")
# Optional per-sample arrays with a variable first axis (one row per box), concatenated when set.
_OPTIONAL_PER_BOX = ("agent_history",)


class StoreError(ValueError):
    """A store on disk is missing, incomplete, corrupt or does not match what was asked."""


# What damaged shard bytes surface as, from a zip header, the deflate stream or a .npy header
# (numpy parses the header with ast.literal_eval: a flipped byte there can give SyntaxError or
# tokenize.TokenError); every reader of a shard turns them into a StoreError naming the file.
DAMAGED_SHARD_ERRORS = (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, ValueError, KeyError, OSError,
                        IndexError, TypeError, EOFError, SyntaxError, tokenize.TokenError)


def _pack(samples: list[DrivingSample]) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {
        "token": np.array([s.token for s in samples], dtype=np.str_),
        "scene": np.array([s.scene for s in samples], dtype=np.str_),
        "timestamp": np.array([s.timestamp for s in samples], dtype=np.float64),
        "command": np.array([s.command for s in samples], dtype=np.int64),
        "context": np.array([json.dumps(s.context, sort_keys=True) for s in samples], dtype=np.str_),
        "n_boxes": np.array([len(s.boxes) for s in samples], dtype=np.int64),
        "n_map": np.array([len(s.map_polylines) for s in samples], dtype=np.int64),
    }
    for name in _FIXED:
        arrays[name] = np.stack([getattr(s, name) for s in samples])
    for name in _PER_BOX + _PER_MAP:
        arrays[name] = np.concatenate([getattr(s, name) for s in samples], axis=0)
    for name in _SENSORS:
        present = [getattr(s, name) is not None for s in samples]
        if all(present):
            arrays[name] = np.stack([getattr(s, name) for s in samples])
        elif any(present):
            raise StoreError(f"field {name!r} is set on some samples of a shard and not on others; a split carries one set of sensors")
    for name in _OPTIONAL_PER_BOX:
        present = [getattr(s, name) is not None for s in samples]
        if all(present):
            arrays[name] = np.concatenate([getattr(s, name) for s in samples], axis=0)
        elif any(present):
            raise StoreError(f"field {name!r} is set on some samples of a shard and not on others; a split carries it for every sample or none")
    return arrays


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Deterministic compressed npz (fixed timestamps), written atomically."""
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buffer.getvalue())


def _unpack(arrays: dict[str, np.ndarray]) -> list[DrivingSample]:
    n_boxes, n_map = arrays["n_boxes"], arrays["n_map"]
    box_start = np.concatenate([[0], np.cumsum(n_boxes)])
    map_start = np.concatenate([[0], np.cumsum(n_map)])
    samples = []
    for i in range(len(arrays["token"])):
        b0, b1 = box_start[i], box_start[i + 1]
        m0, m1 = map_start[i], map_start[i + 1]
        fields = {name: arrays[name][i] for name in _FIXED}
        fields.update({name: arrays[name][b0:b1] for name in _PER_BOX})
        fields.update({name: arrays[name][m0:m1] for name in _PER_MAP})
        fields.update({name: arrays[name][i] if name in arrays else None for name in _SENSORS})
        fields.update({name: arrays[name][b0:b1] if name in arrays else None for name in _OPTIONAL_PER_BOX})
        samples.append(
            DrivingSample(
                token=str(arrays["token"][i]),
                scene=str(arrays["scene"][i]),
                timestamp=float(arrays["timestamp"][i]),
                command=int(arrays["command"][i]),
                context=json.loads(str(arrays["context"][i])),
                **fields,
            )
        )
    return samples


def _shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def _read_manifest(split_dir: Path) -> dict:
    path = split_dir / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise StoreError(f"{path} does not exist: {split_dir} is not a store split (run `causalvad generate`)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise StoreError(f"{path} is not valid JSON ({e}); regenerate the split") from None
    if not isinstance(manifest, dict):
        raise StoreError(f"{path} holds a JSON {type(manifest).__name__}, expected an object; regenerate the split")
    if manifest.get("format") != FORMAT:
        raise StoreError(f"{path}: field 'format' is {manifest.get('format')!r}, expected {FORMAT!r}")
    return manifest


class StoreWriter:
    """Writes one split shard by shard; resumable.

    ``meta`` (JSON-able: generator config, seed, ...) must match the meta of a split already on
    disk, so a resumed generation never mixes two configs.
    """

    def __init__(self, root, split: str, meta: dict, num_shards: int):
        if num_shards <= 0:
            raise StoreError(f"split {split!r}: num_shards must be positive, got {num_shards}")
        self.root = Path(root)
        self.split = split
        self.split_dir = self.root / split
        try:
            self.split_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StoreError(f"cannot create store folder {self.split_dir}: {e.strerror}") from None
        if not os.access(self.split_dir, os.W_OK):
            raise StoreError(f"store folder {self.split_dir} is not writable")
        self.meta = json.loads(json.dumps(meta, sort_keys=True))
        self.num_shards = num_shards
        remove_stale_temps(self.split_dir)
        manifest_path = self.split_dir / "manifest.json"
        if manifest_path.exists():
            old = _read_manifest(self.split_dir)
            if old.get("meta") != self.meta or old.get("num_shards") != num_shards:
                raise StoreError(
                    f"{manifest_path} was written with another config or shard count; "
                    f"write to a new folder or delete {self.split_dir} to start over"
                )
            self.shards = {int(k): v for k, v in old["shards"].items()}
        else:
            self.shards = {}
            self._write_manifest(complete=False)

    def has_shard(self, index: int) -> bool:
        entry = self.shards.get(index)
        if entry is None:
            return False
        path = self.split_dir / entry["file"]
        return path.exists() and path.stat().st_size == entry["bytes"] and sha256_of_file(path) == entry["sha256"]

    def write_shard(self, index: int, samples: list[DrivingSample]) -> None:
        if not 0 <= index < self.num_shards:
            raise StoreError(f"shard index {index} outside 0..{self.num_shards - 1}")
        if not samples:
            raise StoreError(f"split {self.split!r}: shard {index} has no samples")
        for s in samples:
            s.validate(where=f"split {self.split!r} shard {index} sample")
        path = self.split_dir / _shard_name(index)
        try:
            _write_npz(path, _pack(samples))
        except OSError as e:  # disk full, folder gone: name the file (the temp file is already removed)
            raise StoreError(f"cannot write shard {path}: {e.strerror or e}") from None
        scenes = list(dict.fromkeys(s.scene for s in samples))
        self.shards[index] = {
            "file": path.name, "num_samples": len(samples), "num_scenes": len(scenes),
            "bytes": path.stat().st_size, "sha256": sha256_of_file(path),
        }
        self._write_manifest(complete=False)

    def finish(self) -> dict:
        missing = [i for i in range(self.num_shards) if i not in self.shards]
        if missing:
            raise StoreError(f"split {self.split!r}: shards {missing[:10]} were never written")
        return self._write_manifest(complete=True)

    def _write_manifest(self, complete: bool) -> dict:
        manifest = {
            "format": FORMAT,
            "split": self.split,
            "package_version": __version__,
            "meta": self.meta,
            "num_shards": self.num_shards,
            "complete": complete,
            "num_samples": sum(e["num_samples"] for e in self.shards.values()),
            "num_scenes": sum(e["num_scenes"] for e in self.shards.values()),
            "shards": {str(k): self.shards[k] for k in sorted(self.shards)},
        }
        write_json(self.split_dir / "manifest.json", manifest, indent=1, sort_keys=True)
        return manifest


def _check_complete_manifest(manifest: dict, path: Path) -> None:
    """The fields a reader relies on, with their types: a damaged manifest is named, field by field."""
    def bad(field, value, expected):
        raise StoreError(f"{path}: field {field!r} is {value!r}, expected {expected}; the manifest was edited or damaged: "
                         "regenerate the split")

    def is_count(value):
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    if not is_count(manifest.get("num_shards")):
        bad("num_shards", manifest.get("num_shards"), "a count of shards")
    shards = manifest.get("shards")
    if not isinstance(shards, dict):
        bad("shards", shards, "an object of shard entries")
    for key, entry in shards.items():
        if not isinstance(entry, dict):
            bad(f"shards.{key}", entry, "an object with file, bytes, sha256 and num_samples")
        file = entry.get("file")
        if not isinstance(file, str) or Path(file).name != file or not file:
            bad(f"shards.{key}.file", file, "a file name inside the split folder")
        for field in ("bytes", "num_samples"):
            if not is_count(entry.get(field)):
                bad(f"shards.{key}.{field}", entry.get(field), "a non-negative integer")
        if not isinstance(entry.get("sha256"), str):
            bad(f"shards.{key}.sha256", entry.get("sha256"), "a hex digest")


class Store(Sequence):
    """A read-only split: ``len(store)``, ``store[i] -> DrivingSample``, iteration in order.

    Decoded shards are kept in an LRU cache of ``cache_shards`` shards, so random access over a
    split that fits the cache decodes each shard once.
    """

    def __init__(self, root, split: str, verify: bool = True, cache_shards: int = 64):
        self.root = Path(root)
        self.split = split
        split_dir = self.root / split
        if not split_dir.is_dir():
            available = ", ".join(list_splits(self.root)) or "none"
            raise StoreError(f"store {self.root} has no split {split!r} (splits there: {available})")
        self.manifest = _read_manifest(split_dir)
        if not self.manifest.get("complete"):
            raise StoreError(f"{split_dir}/manifest.json: the split is incomplete (generation was interrupted); rerun the same generate command to resume")
        _check_complete_manifest(self.manifest, split_dir / "manifest.json")
        self._files = []
        counts = []
        for index in range(self.manifest["num_shards"]):
            entry = self.manifest["shards"].get(str(index))
            if entry is None:
                raise StoreError(f"{split_dir}/manifest.json: shard {index} is not listed")
            path = split_dir / entry["file"]
            if not path.exists():
                raise StoreError(f"shard {path} is missing (listed in {split_dir}/manifest.json)")
            size = path.stat().st_size
            if size != entry["bytes"]:
                raise StoreError(f"shard {path} is truncated or altered: {size} bytes, manifest says {entry['bytes']}")
            if verify and sha256_of_file(path) != entry["sha256"]:
                raise StoreError(f"shard {path} is altered: its sha256 does not match {split_dir}/manifest.json")
            self._files.append(path)
            counts.append(entry["num_samples"])
        if self.manifest.get("num_samples") != sum(counts):
            raise StoreError(f"{split_dir}/manifest.json: field 'num_samples' is {self.manifest.get('num_samples')!r} but its "
                             f"shards list {sum(counts)} samples; the manifest was edited or damaged: regenerate the split")
        self._counts = counts
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._cache: OrderedDict[int, list[DrivingSample]] = OrderedDict()
        self._frame_index: tuple[np.ndarray, np.ndarray] | None = None
        self._tokens: np.ndarray | None = None
        self.cache_shards = max(1, cache_shards)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def shard_of(self, index: int) -> int:
        return int(np.searchsorted(self._starts, index, side="right") - 1)

    def _load_shard(self, shard: int) -> list[DrivingSample]:
        if shard in self._cache:
            self._cache.move_to_end(shard)
            return self._cache[shard]
        path = self._files[shard]
        try:
            with np.load(path, allow_pickle=False) as npz:
                samples = _unpack({k: npz[k] for k in npz.files})
        except DAMAGED_SHARD_ERRORS as e:
            raise StoreError(f"shard {path} cannot be read ({type(e).__name__}: {e}); regenerate the split") from None
        if len(samples) != self._counts[shard]:
            raise StoreError(f"shard {path} holds {len(samples)} samples but {path.parent}/manifest.json says "
                             f"{self._counts[shard]} (field 'shards.{shard}.num_samples'); the manifest was edited or damaged: "
                             "regenerate the split")
        self._cache[shard] = samples
        while len(self._cache) > self.cache_shards:
            self._cache.popitem(last=False)
        return samples

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        index = int(index)
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range for split {self.split!r} of {len(self)} samples")
        shard = self.shard_of(index)
        return self._load_shard(shard)[index - int(self._starts[shard])]

    def __iter__(self):
        for shard in range(len(self._files)):
            yield from self._load_shard(shard)

    def _small_arrays(self, names: tuple[str, ...]) -> list[np.ndarray]:
        """The per-sample arrays ``names`` of every shard, concatenated in store order. Reads only
        those members of each shard (an npz member is decompressed on its own), never the sensors."""
        parts: list[list[np.ndarray]] = [[] for _ in names]
        for shard, path in enumerate(self._files):
            try:
                with np.load(path, allow_pickle=False) as npz:
                    arrays = [npz[name] for name in names]
            except DAMAGED_SHARD_ERRORS as e:
                raise StoreError(f"shard {path} cannot be read ({type(e).__name__}: {e}); regenerate the split") from None
            for name, array, part in zip(names, arrays, parts):
                if len(array) != self._counts[shard]:
                    raise StoreError(f"shard {path} lists {len(array)} {name}s for {self._counts[shard]} samples "
                                     f"(field 'shards.{shard}.num_samples' of {path.parent}/manifest.json); regenerate the split")
                part.append(array)
        return [np.concatenate(part) if part else np.zeros(0) for part in parts]

    def frame_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(scene (len,) str, timestamp (len,) float64) of every sample, in store order, from those
        two arrays of each shard alone (cached)."""
        if self._frame_index is None:
            scenes, stamps = self._small_arrays(("scene", "timestamp"))
            self._frame_index = (scenes.astype(np.str_), stamps.astype(np.float64))
        return self._frame_index

    def tokens(self) -> np.ndarray:
        """(len,) str: the token of every sample, in store order, from each shard's token array
        alone (cached): listing a nuScenes-sized split's tokens decodes no sample."""
        if self._tokens is None:
            self._tokens = self._small_arrays(("token",))[0].astype(np.str_)
        return self._tokens

    def scene_starts(self) -> np.ndarray:
        """(len,) bool: sample i is the first of its scene (scenes are consecutive in a store)."""
        scenes = self.frame_index()[0]
        return np.concatenate([[True], scenes[1:] != scenes[:-1]]).astype(bool) if len(scenes) else np.zeros(0, bool)


def frame_count(store, limit: int = 0) -> int:
    """How many frames a command over ``store`` covers: its first ``limit`` (0: all of them)."""
    return min(len(store), limit) if limit > 0 else len(store)


def open_store(root, split: str, verify: bool = True) -> Store:
    """Open a split. A split converted from nuScenes with lazy images (an ``images.json`` beside
    its manifest) reads its camera JPEGs on access instead of from the shards."""
    store = Store(root, split, verify=verify)
    image_index = Path(root) / split / LAZY_IMAGE_INDEX
    if image_index.exists():
        return LazyImageStore(store, image_index)
    return store


def remove_stale_temps(folder) -> list[Path]:
    """Delete the hidden ``.NAME.XXXX.tmp`` files an interrupted atomic write left in ``folder``."""
    removed = []
    for path in Path(folder).glob(".*.tmp"):
        if path.is_file():
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                removed.append(path)
    return removed


def list_splits(root) -> list[str]:
    """The splits of the store at ``root``. A file given as ``root``, or a split folder whose
    manifest.json is gone (shards without it), is an error, not a split silently dropped."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise StoreError(f"store path {root} is a file, not a store folder (a folder with one sub-folder per split, "
                         "as `causalvad generate --out FOLDER` writes)")
    if not root.is_dir():
        return []
    for p in sorted(root.iterdir()):
        if p.is_dir() and not (p / "manifest.json").exists() and any(p.glob("shard-*.npz")):
            raise StoreError(f"{p / 'manifest.json'} does not exist but {p} holds shards: the manifest was deleted; "
                             "rerun the generate command that wrote the store (it rewrites the split) or remove the folder")
    return sorted(p.name for p in root.iterdir() if (p / "manifest.json").exists())
