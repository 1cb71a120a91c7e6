"""The audit's file-only path: a planner known only by its predictions files (``audit --predictions DIR``).

Imports: numpy, the store reader, the world fingerprint check, ``engine.inference.load_predictions`` and ``eval.evaluate.align``
(the very checks `causalvad evaluate --predictions` makes), and the file hash.

The contract (docs/external_planners.md)::

    DIR/
      val.npz, cf_jaywalk.npz, ...   one predictions file per audited split of --data W
      pairs/jaywalker.npz, ...       with --pairs P: one per intervention (a split of P)

Each file is what `causalvad predict` writes, of which the audit reads two arrays: ``token`` (N,)
str, every frame of the split exactly once, and ``plan`` (N, 6, 2) float, ego-frame positions
(x right, y forward, m) at 0.5 ... 3.0 s. The tokens are checked against the split as
`evaluate` checks them (``eval.evaluate.align``: every token in the split, none twice, every
frame predicted); a file made on another world is refused there. The plans are put back in
store order, which is the order every audit block reads.

What a file cannot give: the reliance block perturbs what the planner reads (its planning
sites swapped or zeroed, its ego velocity set to 0) and the mediation holds a site at its
factual value; both need the planner itself, so a file-only planner reports them as not
available, with ``FILE_ONLY_REASON``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.data.fingerprint import check_same_world, record_of_arrays
from causalvad.data.store import frame_count
from causalvad.engine.inference import load_predictions
from causalvad.eval.evaluate import align
from causalvad.hashing import sha256_of_file

KIND = "file"
PAIRS_FOLDER = "pairs"
FILE_ONLY_REASON = ("not available for a file-only planner: it needs the planner itself, to perturb what it reads "
                    "(its planning sites swapped, zeroed or held at the factual arm; its ego velocity set to 0), "
                    "and a predictions file holds only the plans of the unperturbed inputs")


def predictions_file(predictions_dir, split: str, pairs: bool = False) -> Path:
    """Where the contract puts the predictions of ``split`` (a world split, or an intervention with ``pairs``)."""
    root = Path(predictions_dir)
    return root / PAIRS_FOLDER / f"{split}.npz" if pairs else root / f"{split}.npz"


class FilePlanner:
    """A planner read from ``predictions_dir``; ``predict(store)`` has ``eval.planners.Planner``'s signature."""

    kind = KIND
    has_sites = False
    model = None

    def __init__(self, predictions_dir, pairs_dir=None):
        self.dir = Path(predictions_dir)
        if not self.dir.is_dir():
            raise FileNotFoundError(f"--predictions {self.dir}: no such folder; expected one predictions file per split "
                                    f"(SPLIT.npz) and per intervention (pairs/NAME.npz), as `causalvad predict` writes them")
        self.spec = str(predictions_dir)
        self.pairs_dir = None if pairs_dir is None else Path(pairs_dir).resolve()
        self.record: dict = {"predictions_dir": str(predictions_dir), "files": {}, "world_checks": {}}
        self.data_dir = None

    def check_files(self, data_dir, splits, interventions) -> None:
        """Every file the audit will read is there (before any work); the error names the first missing one.
        ``data_dir`` is the world every file must have been made on (pair splits too: their pairs come from it)."""
        self.data_dir = data_dir
        for root, split, pairs in [(data_dir, s, False) for s in splits] + [(self.pairs_dir, i, True) for i in interventions]:
            self._file(root, split, pairs)

    def _file(self, root, split: str, pairs: bool) -> Path:
        path = predictions_file(self.dir, split, pairs)
        if not path.exists():
            what = f"intervention {split!r} of --pairs {root}" if pairs else f"split {split!r} of --data {root}"
            raise FileNotFoundError(f"--predictions {self.dir}: no {path.relative_to(self.dir)} for {what}; write it with "
                                    f"`causalvad predict --data {root} --split {split} --out {path}` or the "
                                    "planner's own writer (docs/external_planners.md)")
        return path

    def _file_for(self, store) -> Path:
        pairs = self.pairs_dir is not None and Path(store.root).resolve() == self.pairs_dir
        return self._file(store.root, store.split, pairs)

    def predict(self, store, limit: int = 0, perturb: dict | None = None, progress: bool = False) -> dict:
        """{'token': (n,) str, 'plan': (n, 6, 2) m} of the first ``limit`` frames (0 = all) of ``store``, in store order."""
        if perturb:
            raise ValueError(f"--predictions {self.dir}: a predictions file cannot be perturbed ({perturb}); {FILE_ONLY_REASON}")
        path = self._file_for(store)
        preds = load_predictions(path)
        rel = str(path.relative_to(self.dir))
        if self.data_dir is not None:  # the world first: two worlds can share every token name
            self.record["world_checks"][rel] = check_same_world(record_of_arrays(preds), f"predictions file {path}", self.data_dir)
        _, order, plans = align(preds, store, limit=0, allow_partial=False, source=f"predictions file {path}")
        self.record["files"][rel] = sha256_of_file(path)
        in_store = np.empty((len(order), 6, 2), dtype=np.float64)
        in_store[order] = np.asarray(plans, dtype=np.float64)
        tokens = np.empty(len(order), dtype=object)
        tokens[order] = [str(t) for t in preds["token"]]
        n = frame_count(store, limit)
        return {"token": tokens[:n].astype(np.str_), "plan": in_store[:n]}
