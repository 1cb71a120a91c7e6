"""The confounder dictionary: the prototypes Z_o, Z_m, Z_a and where they came from.

On disk one safetensors file: tensors ``Z_o (k_o,D)``, ``Z_m (k_m,D)``, ``Z_a (k_a,D)``
(float32) and string metadata (k, algorithm, seed, embedding width, the SHA-256 of the
checkpoint it was built from, the backend, how the queries were collected and how many, and
``tensor_sha256``: the SHA-256 of the three tensors' names, shapes and bytes).
Writing is atomic (temp file + rename); reading never executes code, verifies the content hash
(a flipped byte in the tensor data is an error) and refuses NaN or inf prototypes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save

from causalvad.atomic import atomic_write_bytes

FORMAT = "causalvad.confounder_dictionary"
VERSION = 1
TENSOR_NAMES = ("Z_o", "Z_m", "Z_a")


class DictionaryError(ValueError):
    """A dictionary file that cannot be read, or one that does not fit the model."""


def tensor_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over each of Z_o, Z_m, Z_a as float32: its name, shape and little-endian bytes."""
    digest = hashlib.sha256()
    for name in TENSOR_NAMES:
        t = tensors[name].detach().to("cpu", torch.float32).contiguous()
        digest.update(f"{name}:{tuple(t.shape)}:".encode())
        digest.update(t.numpy().astype("<f4").tobytes())
    return digest.hexdigest()


@dataclass
class ConfounderDictionary:
    """Z_o (k_o,D) object, Z_m (k_m,D) map and Z_a (k_a,D) agent prototypes.

    ``collection`` says which queries were clustered (collect mode and thresholds), ``counts``
    how many (samples seen, rows collected per set). ``path`` is the file it was loaded from
    (not saved; it names the file in errors); ``world_fingerprint`` the store collected on (saved
    in the metadata when known).
    """

    Z_o: torch.Tensor
    Z_m: torch.Tensor
    Z_a: torch.Tensor
    algorithm: str
    seed: int
    checkpoint_hash: str
    backend: str = "sklearn"
    collection: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    path: str | None = None
    world_fingerprint: str | None = None  # of the store it was collected on (``data/fingerprint.py``); None: unrecorded

    def __post_init__(self):
        widths = {name: tuple(getattr(self, name).shape) for name in TENSOR_NAMES}
        for name, shape in widths.items():
            if len(shape) != 2 or shape[0] < 1:
                raise DictionaryError(f"{self._where()}: tensor {name} has shape {shape}; expected (k, D) with k >= 1")
            if not torch.isfinite(getattr(self, name)).all():
                raise DictionaryError(f"{self._where()}: tensor {name} holds NaN or inf; expected finite prototypes "
                                      "(rebuild it with `causalvad build-dictionary`)")
        if len({shape[1] for shape in widths.values()}) != 1:
            raise DictionaryError(f"{self._where()}: tensors have different widths {widths}; expected one embedding width D")

    @property
    def k(self) -> tuple[int, int, int]:
        return tuple(int(getattr(self, name).shape[0]) for name in TENSOR_NAMES)

    @property
    def embed_dim(self) -> int:
        return int(self.Z_o.shape[1])

    def _where(self) -> str:
        return f"confounder dictionary {self.path}" if self.path else "confounder dictionary (not from a file)"

    def check_compatible(self, embed_dim: int, k=None, checkpoint_hash: str | None = None) -> None:
        """Raise ``DictionaryError`` naming the file and the field that does not match."""
        if int(embed_dim) != self.embed_dim:
            raise DictionaryError(
                f"{self._where()}: field 'embed_dim' is {self.embed_dim} but the model's embedding width is "
                f"{int(embed_dim)}; build the dictionary from a model of the same width"
            )
        if k is not None and tuple(int(v) for v in k) != self.k:
            raise DictionaryError(
                f"{self._where()}: field 'k' is {list(self.k)} but {list(k)} was expected (scis.k); "
                f"set scis.k={list(self.k)} or build a dictionary with k={list(k)}"
            )
        if checkpoint_hash is not None and checkpoint_hash != self.checkpoint_hash:
            raise DictionaryError(
                f"{self._where()}: field 'checkpoint_hash' is {self.checkpoint_hash!r} but the checkpoint given "
                f"hashes to {checkpoint_hash!r}; the dictionary was built from a different checkpoint"
            )

    def metadata(self) -> dict[str, str]:
        return {
            "format": FORMAT,
            "version": str(VERSION),
            "k": json.dumps(list(self.k)),
            "embed_dim": str(self.embed_dim),
            "algorithm": self.algorithm,
            "seed": str(int(self.seed)),
            "checkpoint_hash": self.checkpoint_hash,
            "backend": self.backend,
            "collection": json.dumps(self.collection, sort_keys=True),
            "counts": json.dumps(self.counts, sort_keys=True),
            "tensor_sha256": tensor_sha256({name: getattr(self, name) for name in TENSOR_NAMES}),
            **({"world_fingerprint": self.world_fingerprint} if self.world_fingerprint else {}),
        }

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        tensors = {name: getattr(self, name).detach().to("cpu", torch.float32).contiguous() for name in TENSOR_NAMES}
        data = save(tensors, metadata=self.metadata())
        atomic_write_bytes(path, data)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ConfounderDictionary":
        path = Path(path)
        where = f"confounder dictionary {path}"
        if not path.is_file():
            raise DictionaryError(f"{where} does not exist")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                names = set(f.keys())
                missing = [n for n in TENSOR_NAMES if n not in names]
                if missing:
                    raise DictionaryError(f"{where} lacks tensor(s) {', '.join(missing)}; expected {', '.join(TENSOR_NAMES)}")
                tensors = {n: f.get_tensor(n) for n in TENSOR_NAMES}
        except DictionaryError:
            raise
        except Exception as e:  # safetensors raises its own error types for damaged headers/data
            raise DictionaryError(f"{where} is not a readable safetensors file ({type(e).__name__}: {e})") from None
        if meta.get("format") != FORMAT:
            raise DictionaryError(f"{where}: metadata 'format' is {meta.get('format')!r}; expected {FORMAT!r}")
        if meta.get("version") != str(VERSION):
            raise DictionaryError(f"{where}: metadata 'version' is {meta.get('version')!r}; this code reads version {VERSION}")

        def field_value(name, parse):
            if name not in meta:
                raise DictionaryError(f"{where}: metadata lacks field {name!r}")
            try:
                return parse(meta[name])
            except (ValueError, TypeError) as e:
                raise DictionaryError(f"{where}: metadata field {name!r} is {meta[name]!r}, which does not parse ({e})") from None

        if "tensor_sha256" in meta:
            if tensor_sha256(tensors) != meta["tensor_sha256"]:
                raise DictionaryError(f"{where}: the tensor data does not match metadata field 'tensor_sha256'; the file "
                                      "is damaged or was edited: rebuild it with `causalvad build-dictionary`")
        else:
            warnings.warn(f"{where} has no metadata field 'tensor_sha256' (written by an older version), so its "
                          "tensor data cannot be verified; rebuild it to add one", stacklevel=2)
        k = field_value("k", json.loads)
        embed_dim = field_value("embed_dim", int)
        dictionary = cls(
            Z_o=tensors["Z_o"], Z_m=tensors["Z_m"], Z_a=tensors["Z_a"],
            algorithm=field_value("algorithm", str),
            seed=field_value("seed", int),
            checkpoint_hash=field_value("checkpoint_hash", str),
            backend=field_value("backend", str),
            collection=field_value("collection", json.loads),
            counts=field_value("counts", json.loads),
            path=str(path),
            world_fingerprint=meta.get("world_fingerprint"),
        )
        if list(dictionary.k) != list(k):
            raise DictionaryError(f"{where}: metadata field 'k' is {k} but the tensors hold {list(dictionary.k)} prototypes")
        if dictionary.embed_dim != embed_dim:
            raise DictionaryError(f"{where}: metadata field 'embed_dim' is {embed_dim} but the tensors are {dictionary.embed_dim} wide")
        return dictionary

    def describe(self) -> dict:
        """Plain summary for run records (no tensors)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in TENSOR_NAMES}
        out.update(k=list(self.k), embed_dim=self.embed_dim)
        return out
