import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from causalvad.scis.cluster import ClusteringError, cluster
from causalvad.scis.config import SCISConfig

K, D = 5, 16


def _blobs(n_per=400, std=0.2, seed=0):
    rng = np.random.default_rng(seed)
    centres = 10.0 * np.eye(K, D) + rng.normal(size=(1, D))  # pairwise distance 14.1
    labels = np.repeat(np.arange(K), n_per)
    data = centres[labels] + std * rng.normal(size=(len(labels), D))
    order = rng.permutation(len(labels))
    return data[order].astype(np.float32), centres


def _max_centre_error(found, centres):
    cost = np.linalg.norm(found[:, None, :] - centres[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    return cost[rows, cols].max()


# Small tuning so the mini-batch path is taken on 2000 rows.
STREAMED = SCISConfig(minibatch_threshold=1000, minibatch_init_rows=300, minibatch_block_rows=500,
                      minibatch_size=128, minibatch_epochs=2)
SMALL_PAM = SCISConfig(kmedoids_subsample=600)


@pytest.mark.parametrize("algorithm,cfg,tolerance", [
    ("kmeans++", SCISConfig(), 0.1),
    ("kmeans", SCISConfig(), 0.1),
    ("kmeans++", STREAMED, 0.15),
    ("kmeans", STREAMED, 0.15),
    ("kmedoids", SMALL_PAM, 0.8),   # medoids are data points; a point's noise is 0.2*sqrt(16) = 0.8
])
def test_each_algorithm_recovers_well_separated_blobs(algorithm, cfg, tolerance):
    data, centres = _blobs()
    found = cluster(data, K, algorithm, seed=3, cfg=cfg)
    assert found.shape == (K, D) and found.dtype == np.float32
    assert _max_centre_error(found, centres) < tolerance


@pytest.mark.parametrize("algorithm", ["kmeans++", "kmeans"])
def test_faiss_backend_recovers_blobs(algorithm):
    pytest.importorskip("faiss")
    data, centres = _blobs()
    found = cluster(data, K, algorithm, seed=0, backend="faiss")
    assert _max_centre_error(found, centres) < 0.1
    assert np.array_equal(found, cluster(data, K, algorithm, seed=0, backend="faiss"))


@pytest.mark.parametrize("algorithm,cfg", [
    ("kmeans++", SCISConfig()), ("kmeans", SCISConfig()), ("kmedoids", SMALL_PAM),
    ("kmeans++", STREAMED), ("kmeans", STREAMED),
])
def test_clustering_is_deterministic_for_a_seed(algorithm, cfg):
    # Overlapping data (one wide Gaussian), where the result does depend on the random choices.
    data = np.random.default_rng(1).normal(size=(1500, 8)).astype(np.float32)
    first = cluster(data, 6, algorithm, seed=7, cfg=cfg)
    assert np.array_equal(first, cluster(data, 6, algorithm, seed=7, cfg=cfg))
    assert not np.array_equal(first, cluster(data, 6, algorithm, seed=8, cfg=cfg))


class _CountingRows:
    """An (N,D) array that records the largest number of rows read at once."""

    def __init__(self, array):
        self.array, self.shape, self.ndim, self.largest = array, array.shape, array.ndim, 0

    def __len__(self):
        return len(self.array)

    def __getitem__(self, index):
        out = self.array[index]
        self.largest = max(self.largest, len(out))
        return out

    def __array__(self, dtype=None):
        raise AssertionError("the streamed path must not load the whole set")


def test_streamed_path_reads_bounded_blocks_from_a_memmap(tmp_path):
    data, centres = _blobs()
    path = tmp_path / "rows.f32"
    data.tofile(path)
    memmap = np.memmap(path, dtype=np.float32, mode="r", shape=data.shape)
    counting = _CountingRows(memmap)
    found = cluster(counting, K, "kmeans++", seed=0, cfg=STREAMED)
    assert counting.largest <= STREAMED.minibatch_block_rows
    assert _max_centre_error(found, centres) < 0.15


def test_too_few_rows_and_unknown_names_are_clear_errors():
    with pytest.raises(ClusteringError, match="object queries: 3 rows collected but k=5"):
        cluster(np.zeros((3, 4), np.float32), 5, name="object queries")
    with pytest.raises(ClusteringError, match="unknown clustering algorithm"):
        cluster(np.zeros((30, 4), np.float32), 5, "dbscan")
    with pytest.raises(ClusteringError, match="no k-medoids"):
        cluster(np.zeros((30, 4), np.float32), 5, "kmedoids", backend="faiss")
