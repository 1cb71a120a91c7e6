"""The interventional control's training data: a share of the train frames replaced by both arms
of paired do()-interventions drawn from the train SCM (``train.pairs=DIR train.pair_share=S``).

Observational data almost never holds a cause present before the ego has reacted (its onset);
a pair (factual, do(X=x)) of ``causalvad interventions`` holds exactly that. The mix, for the N
frames the run trains on (the train split less any ``train.select_on`` holdout):

  P = round(S * N / 2) pairs, drawn without replacement from every pair of every intervention in
      DIR (pooled, a seeded permutation); fewer than P in DIR is an error (no pair is repeated);
  2 P of the N train frames are dropped (a seeded draw) and the 2 P arms take their place,
so the run still trains on exactly N frames per epoch: ``steps_per_epoch``, the warm-up, the cosine
and ``max_steps`` are those of the run without pairs. The draws use ``train.seed`` on a stream of
their own, so a resumed run rebuilds the same mix; the sampler then shuffles the N frames as ever
(the two arms of a pair need not share a batch). Each arm is its own one-frame scene: a temporal
model's queue gives it no previous frame (a pair's arms are single key frames).

The run records both stores (``record``): the train split's and the pairs folder's SHA-256 (of
their manifests, which name every shard's SHA-256, and of pairs.json), the pairs' seed and the
counts; in every checkpoint and in summary.json, and a resume whose stores changed is refused.

Training pairs and audit pairs are kept apart: ``check_pairs_apart(train_dir, audit_dir)`` refuses
two folders that share a pairs seed or a base scene (the factual arm's ego pose, past, status and
map), naming both. The audit calls it with the run's recorded folder.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from causalvad.config import from_dict, to_dict
from causalvad.data.store import list_splits, open_store
from causalvad.errors import ConfigError
from causalvad.hashing import sha256_of_file
from causalvad.world.config import WorldConfig

PAIR_MIX_STREAM = 0x9A125  # the mix's own random stream, apart from every other use of train.seed
ARMS = ("factual", "intervened")


class PairsOverlapError(ValueError):
    """Training pairs and audit pairs share a seed or a base scene."""


def _pairs_index(pairs_dir: Path) -> dict:
    path = pairs_dir / "pairs.json"
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path} is not valid JSON ({e}); rerun `causalvad interventions`") from None
    return data if isinstance(data, dict) else {}


def pair_splits(pairs_dir) -> list[str]:
    """The intervention splits of a pairs folder: pairs.json's order, else the folder's splits."""
    root = Path(pairs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"train.pairs={root}: no such folder; expected the output of `causalvad interventions`")
    table = _pairs_index(root).get("interventions")
    names = list(table) if isinstance(table, dict) and table else list_splits(root)
    if not names:
        raise FileNotFoundError(f"train.pairs={root}: neither pairs.json nor any store split is there")
    return names


def pairs_sha256(pairs_dir) -> str:
    """One SHA-256 over pairs.json (when present) and every split's manifest, in split order."""
    root = Path(pairs_dir)
    digest = hashlib.sha256()
    files = ([root / "pairs.json"] if (root / "pairs.json").is_file() else []) + [root / n / "manifest.json" for n in pair_splits(root)]
    for f in files:
        digest.update(f"{f.relative_to(root)}:{sha256_of_file(f)}\n".encode())
    return digest.hexdigest()


def store_sha256(data_dir, split: str = "train") -> str:
    """The SHA-256 of a split's manifest (it names every shard's SHA-256)."""
    return sha256_of_file(Path(data_dir) / split / "manifest.json")


def list_pairs(pairs_dir) -> list[tuple[str, int, int]]:
    """Every pair of the folder as (split, factual index, intervened index), splits in order, pairs in
    the order their first arm appears. Arms are told by their tokens, ``NAME-ID-factual`` /
    ``NAME-ID-intervened`` (``causalvad interventions``); a pair missing an arm is an error."""
    root = Path(pairs_dir)
    out = []
    for split in pair_splits(root):
        arms: dict[str, dict[str, int]] = {}
        for i, token in enumerate(open_store(root, split).tokens()):
            key, _, arm = str(token).rpartition("-")
            if arm not in ARMS or not key:
                raise ValueError(f"{root / split}: token {token!r} does not end in -factual or -intervened; not a pairs store")
            if arm in arms.setdefault(key, {}):
                raise ValueError(f"{root / split}: pair {key!r} has two {arm!r} arms")
            arms[key][arm] = i
        broken = [k for k, a in arms.items() if len(a) != 2]
        if broken:
            raise ValueError(f"{root / split}: {len(broken)} pair(s) lack an arm (first: {broken[0]!r})")
        out += [(split, a["factual"], a["intervened"]) for a in arms.values()]
    return out


def _world_config_dict(data_dir):
    """The train world's config as a dict, or None for a store that is not a Causal Driving World."""
    from causalvad.world.pairs_store import read_world_config  # heavy: scipy, shapely

    try:
        return to_dict(read_world_config(data_dir))
    except ValueError:  # StoreError / ConfigError: not a world store
        return None


def check_same_scm(data_dir, pairs_dir) -> bool:
    """Refuse pairs drawn from another SCM than the train world's; True when both configs were known and compared."""
    recorded = _pairs_index(Path(pairs_dir)).get("world_config")
    world = _world_config_dict(data_dir)
    if not isinstance(recorded, dict) or world is None:
        return False
    try:
        recorded = to_dict(from_dict(WorldConfig, recorded))
    except ConfigError as e:
        raise ConfigError(f"train.pairs={pairs_dir}: pairs.json's world_config does not fit this version's world ({e}); "
                          "redraw the pairs with this version (`causalvad interventions`)") from None
    if recorded != world:
        raise ConfigError(f"train.pairs={pairs_dir} was drawn from another world than {data_dir} (pairs.json's "
                          f"world_config differs from {data_dir}/train/manifest.json's): the interventional control's "
                          "pairs must come from the train SCM (`causalvad interventions --data` the train world)")
    return True


class PairMixedStore(Sequence):
    """The base store's frames at 0 .. len(base)-1, then the chosen arms at len(base) + j.
    ``arms``: (pairs store, index) per arm. What the training loop and the temporal queue read."""

    def __init__(self, base, arms: list[tuple[object, int]], split: str = "train"):
        self.base, self.arms, self.split = base, list(arms), split

    def __len__(self) -> int:
        return len(self.base) + len(self.arms)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = int(i)
        if i < len(self.base):
            return self.base[i]
        store, index = self.arms[i - len(self.base)]
        return store[index]

    def frame_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(scene, timestamp): the base's, then one scene of its own per arm (no queue history)."""
        scenes, times = self.base.frame_index() if hasattr(self.base, "frame_index") else (
            np.array([s.scene for s in self.base]), np.array([s.timestamp for s in self.base], dtype=np.float64))
        tokens = [f"pair-arm:{store.root}:{store.split}:{index}" for store, index in self.arms]
        return (np.concatenate([scenes.astype(np.str_), np.array(tokens, dtype=np.str_)]),
                np.concatenate([times.astype(np.float64), np.zeros(len(tokens))]))

    def scene_starts(self) -> np.ndarray:
        scenes, _ = self.frame_index()
        return np.concatenate([[True], scenes[1:] != scenes[:-1]]) if len(scenes) else np.zeros(0, bool)


def mix_pairs(base, train_indices: Sequence[int], train_cfg, data_dir):
    """-> (store, indices, record): ``store`` a PairMixedStore over ``base``, ``indices`` the N
    frames to train on (len(train_indices) exactly), ``record`` what the run writes down (module doc)."""
    pairs_dir = Path(train_cfg.pairs)
    n = len(train_indices)
    pairs = list_pairs(pairs_dir)
    wanted = int(round(train_cfg.pair_share * n / 2))
    if wanted > len(pairs):
        raise ConfigError(f"train.pair_share={train_cfg.pair_share} of {n} train frames needs {wanted} pairs, but "
                          f"train.pairs={pairs_dir} holds {len(pairs)}; draw more (`causalvad interventions --pairs`) or lower the share")
    if 2 * wanted >= n:
        raise ConfigError(f"train.pair_share={train_cfg.pair_share} would replace {2 * wanted} of {n} train frames; keep some")
    scm_checked = check_same_scm(data_dir, pairs_dir)
    rng = np.random.default_rng([int(train_cfg.seed), PAIR_MIX_STREAM])
    chosen = np.sort(rng.permutation(len(pairs))[:wanted])
    dropped = set(rng.permutation(n)[:2 * wanted].tolist())
    stores = {split: open_store(pairs_dir, split) for split in pair_splits(pairs_dir)}
    arms, per_intervention = [], {}
    for j in chosen:
        split, fact, intv = pairs[j]
        arms += [(stores[split], fact), (stores[split], intv)]
        per_intervention[split] = per_intervention.get(split, 0) + 1
    kept = [int(train_indices[i]) for i in range(n) if i not in dropped]
    indices = kept + list(range(len(base), len(base) + len(arms)))
    record = {
        "pairs_dir": str(pairs_dir.resolve()), "pair_share": float(train_cfg.pair_share), "frames": n,
        "pairs_used": int(wanted), "frames_replaced": 2 * int(wanted), "pairs_available": len(pairs),
        "per_intervention": per_intervention, "pairs_seed": _pairs_index(pairs_dir).get("seed"),
        "same_scm_checked": scm_checked,
        "train_store_sha256": store_sha256(data_dir), "pairs_sha256": pairs_sha256(pairs_dir),
    }
    return PairMixedStore(base, arms), indices, record


def check_resumed_pairs(state: dict, record: dict | None, where) -> None:
    """A resumed run must mix the same stores it started with (their hashes)."""
    before = state.get("pairs")
    if before is None and record is None:
        return
    keys = ("train_store_sha256", "pairs_sha256", "pairs_used")
    if before is None or record is None or any(before.get(k) != record.get(k) for k in keys):
        raise ConfigError(f"{where} was trained with pairs {before and {k: before.get(k) for k in keys}}, but the run now "
                          f"mixes {record and {k: record.get(k) for k in keys}}: the train store or train.pairs changed; "
                          "resuming would not continue the same run (start a new run folder)")


def base_scene_keys(pairs_dir) -> dict[str, str]:
    """{fingerprint: token} of every factual arm's base scene: SHA-256 of its ego pose, ego history,
    ego status and map polylines (rounded to the millimetre), the state a base scene fixes."""
    root = Path(pairs_dir)
    out, stores = {}, {}
    for split, fact, _ in list_pairs(root):
        if split not in stores:  # one store per split, so each shard is read once, not once per pair
            stores[split] = open_store(root, split)
        s = stores[split][fact]
        digest = hashlib.sha256()
        for a in (s.ego_pose, s.ego_history, s.ego_status, s.map_polylines):
            digest.update(np.round(np.asarray(a, np.float64), 3).tobytes())
        out.setdefault(digest.hexdigest(), f"{split}/{s.token}")
    return out


def check_pairs_apart(train_pairs_dir, audit_pairs_dir) -> None:
    """Raise ``PairsOverlapError`` naming both folders when the training pairs and the audit pairs
    share a pairs seed (pairs.json ``seed``) or a base scene (``base_scene_keys``)."""
    a, b = Path(train_pairs_dir), Path(audit_pairs_dir)
    if a.resolve() == b.resolve():
        raise PairsOverlapError(f"training pairs {a} and audit pairs {b} are the same folder; draw the training pairs "
                                "with another seed (`causalvad interventions --seed`)")
    seed_a, seed_b = _pairs_index(a).get("seed"), _pairs_index(b).get("seed")
    if seed_a is not None and seed_a == seed_b:
        raise PairsOverlapError(f"training pairs {a} and audit pairs {b} share seed {seed_a} (pairs.json); draw the "
                                "training pairs with another seed (`causalvad interventions --seed`)")
    keys_a, keys_b = base_scene_keys(a), base_scene_keys(b)
    shared = [k for k in keys_a if k in keys_b]
    if shared:
        raise PairsOverlapError(f"training pairs {a} and audit pairs {b} share {len(shared)} base scene(s) (first: "
                                f"{keys_a[shared[0]]} in {a} is {keys_b[shared[0]]} in {b}); training pairs must not "
                                "hold an audit pair's base scene")
