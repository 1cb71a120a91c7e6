"""Cluster one set of query embeddings into k prototypes (the rows of Z_o, Z_m or Z_a).

``cluster(embeddings (N,D), k, algorithm, seed, ...) -> centres (k,D) float32``. The input may
be an in-memory array or a read-only ``np.memmap`` of the spilled queries; sets larger than
``minibatch_threshold`` rows are never loaded whole.

  kmeans++  scikit-learn KMeans, k-means++ init (the paper's default)
  kmeans    scikit-learn KMeans, random init (plain Lloyd's K-means)
  kmedoids  FasterPAM (``kmedoids`` package) on a uniform random subsample of
            ``kmedoids_subsample`` rows (the distance matrix is n^2), PAM BUILD init
  large sets (k-means / k-means++): MiniBatchKMeans from a full K-means on a random
            subsample, then ``partial_fit`` over blocks streamed from disk
  backend faiss: faiss.Kmeans on a random subsample of at most ``faiss_max_rows`` rows
            (k-means++ init computed by scikit-learn on the subsample, or faiss's random init)

Every random choice draws from ``seed``: the same data and seed give the same centres.
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from causalvad.scis.config import ALGORITHMS, BACKENDS, SCISConfig


class ClusteringError(ValueError):
    pass


def _read_rows(embeddings, rows: np.ndarray, block: int = 65_536) -> np.ndarray:
    """Gather sorted row indices from an array or memmap, in blocks (bounded memory)."""
    rows = np.sort(rows)
    out = np.empty((len(rows), embeddings.shape[1]), dtype=np.float32)
    for start in range(0, len(rows), block):
        out[start:start + block] = embeddings[rows[start:start + block]]
    return out


def random_subsample(embeddings, size: int, rng: np.random.Generator) -> np.ndarray:
    """A uniform random subsample of ``min(size, N)`` rows, without replacement, as float32 (n,D)."""
    n = len(embeddings)
    if size >= n:
        return np.asarray(embeddings, dtype=np.float32)
    return _read_rows(embeddings, rng.choice(n, size=size, replace=False))


def _n_init(algorithm: str, n_init: int) -> int:
    if n_init > 0:
        return n_init
    return 1 if algorithm == "kmeans++" else 10  # scikit-learn's "auto" rule


def _kmeans_in_memory(data: np.ndarray, k: int, algorithm: str, seed: int, n_init: int, max_iter: int) -> np.ndarray:
    from sklearn.cluster import KMeans  # heavy: scikit-learn

    km = KMeans(n_clusters=k, init="k-means++" if algorithm == "kmeans++" else "random",
                n_init=_n_init(algorithm, n_init), max_iter=max_iter, random_state=seed)
    km.fit(data)
    return km.cluster_centers_.astype(np.float32)


def _kmeans_streamed(embeddings, k: int, algorithm: str, seed: int, cfg: SCISConfig, progress: bool) -> np.ndarray:
    """MiniBatchKMeans over blocks read from disk; starts from K-means on a random subsample."""
    from sklearn.cluster import MiniBatchKMeans  # heavy: scikit-learn

    rng = np.random.default_rng(seed)
    init_data = random_subsample(embeddings, max(cfg.minibatch_init_rows, k), rng)
    init = _kmeans_in_memory(init_data, k, algorithm, seed, cfg.n_init, cfg.max_iter)
    mbk = MiniBatchKMeans(n_clusters=k, init=init, n_init=1, batch_size=cfg.minibatch_size,
                          random_state=seed, compute_labels=False)
    n = len(embeddings)
    starts = np.arange(0, n, cfg.minibatch_block_rows)
    total = cfg.minibatch_epochs * len(starts)
    with tqdm(total=total, desc=f"mini-batch k-means (k={k}, {n} rows)", unit="block", disable=not progress) as bar:
        for _ in range(cfg.minibatch_epochs):
            for start in rng.permutation(starts):
                block = np.asarray(embeddings[start:start + cfg.minibatch_block_rows], dtype=np.float32)
                block = block[rng.permutation(len(block))]
                for b in range(0, len(block), cfg.minibatch_size):
                    batch = block[b:b + cfg.minibatch_size]
                    if len(batch) >= k:  # a tail shorter than k cannot update k centres usefully
                        mbk.partial_fit(batch)
                bar.update(1)
    return mbk.cluster_centers_.astype(np.float32)


def _kmedoids(embeddings, k: int, seed: int, cfg: SCISConfig) -> np.ndarray:
    import kmedoids  # heavy: kmedoids
    from sklearn.metrics.pairwise import euclidean_distances  # heavy: scikit-learn

    rng = np.random.default_rng(seed)
    sub = random_subsample(embeddings, cfg.kmedoids_subsample, rng)
    distances = euclidean_distances(sub, sub)
    result = kmedoids.fasterpam(distances, k, max_iter=cfg.max_iter, init="build", random_state=seed, n_cpu=1)
    return sub[np.asarray(result.medoids)].astype(np.float32)


def _faiss(embeddings, k: int, algorithm: str, seed: int, cfg: SCISConfig) -> np.ndarray:
    try:
        import faiss  # optional: faiss-cpu, the [faiss] extra
    except ImportError:
        raise ClusteringError("scis.backend=faiss needs the faiss package: pip install 'causalvad[faiss]'") from None
    from sklearn.cluster import kmeans_plusplus  # heavy: scikit-learn

    rng = np.random.default_rng(seed)
    data = np.ascontiguousarray(random_subsample(embeddings, cfg.faiss_max_rows, rng))
    best, best_objective = None, np.inf
    for run in range(_n_init(algorithm, cfg.n_init)):  # restarts as scikit-learn's n_init; keep the lowest inertia
        # max_points_per_centroid: faiss would otherwise quietly subsample to 256 rows per centre.
        km = faiss.Kmeans(data.shape[1], k, niter=cfg.faiss_niter, seed=seed + run,
                          max_points_per_centroid=len(data) // k + 1, verbose=False)
        init = None
        if algorithm == "kmeans++":
            init, _ = kmeans_plusplus(data, k, random_state=seed + run)
            init = np.ascontiguousarray(init, dtype=np.float32)
        km.train(data, init_centroids=init)
        if km.obj[-1] < best_objective:
            best, best_objective = np.asarray(km.centroids, dtype=np.float32), km.obj[-1]
    return best


def cluster(embeddings, k: int, algorithm: str = "kmeans++", seed: int = 0, backend: str = "sklearn",
            cfg: SCISConfig | None = None, name: str = "embeddings", progress: bool = False) -> np.ndarray:
    """embeddings (N,D) array or memmap -> centres (k,D) float32. ``cfg`` supplies the tuning
    fields (thresholds, subsample sizes); ``name`` names the set in errors."""
    cfg = cfg or SCISConfig()
    if algorithm not in ALGORITHMS:
        raise ClusteringError(f"unknown clustering algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
    if backend not in BACKENDS:
        raise ClusteringError(f"unknown clustering backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if getattr(embeddings, "ndim", 0) != 2:
        raise ClusteringError(f"{name}: expected an (N, D) array, got shape {getattr(embeddings, 'shape', None)}")
    n = len(embeddings)
    if n < k:
        raise ClusteringError(
            f"{name}: {n} rows collected but k={k} prototypes asked for; collect more samples, lower k, "
            f"or use scis.collect=all / lower thresholds"
        )
    if backend == "faiss":
        if algorithm == "kmedoids":
            raise ClusteringError("the faiss backend has no k-medoids; use backend sklearn for algorithm kmedoids")
        return _faiss(embeddings, k, algorithm, seed, cfg)
    if algorithm == "kmedoids":
        return _kmedoids(embeddings, k, seed, cfg)
    if n > cfg.minibatch_threshold:
        return _kmeans_streamed(embeddings, k, algorithm, seed, cfg, progress)
    return _kmeans_in_memory(np.asarray(embeddings, dtype=np.float32), k, algorithm, seed, cfg.n_init, cfg.max_iter)
