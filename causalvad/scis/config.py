"""``SCISConfig``: which SCIS modules a run uses, how its confounder dictionary is built, and
the initial values the paper leaves open.

Given by the paper (CausalVAD, Algorithm S.1 and its ablations):
  mode       none | pdm | idm | both (the ablation switches: baseline, PDM only, IDM only, both)
  k          (k_o, k_m, k_a) dictionary sizes, default (10, 3, 6); ablations (5, 2, 3), (20, 5, 10)
  algorithm  kmeans++ (default) | kmeans (plain Lloyd, random init) | kmedoids

Our choices (the paper does not give them), each a field below:

Collection (which queries go into the clustering):
  collect = "all" (default): every query of the last decoder layer, as the paper describes
  ("collect the object, map and agent query embeddings of every train sample").
  collect = "confident": only queries whose detector is confident, so that the dictionary is
  built from queries that describe something in the scene rather than from the many
  background queries (about 290 of VAD's 300 object queries are unmatched in a typical frame).
  Confidence = max over classes of sigmoid(logit), the score VAD's focal-loss heads give.
  An object query is kept if its confidence >= ``object_threshold``, a map element query if
  its map-class confidence >= ``map_threshold``. An agent query is VAD's object query carried
  into motion (same index), so it is kept if the *object* confidence of that query >=
  ``agent_threshold``. The thresholds default to 0.5, the score VAD itself uses to call a
  prediction present (its ego-agent and ego-boundary losses).
  collect = "matched": only queries the Hungarian matcher assigns to a ground-truth object or
  map element on the train frame (the last decoder layer's matching, with the run's
  ``model.loss`` cost weights, exactly as the losses match): the queries that describe a real
  thing, by the targets instead of a score threshold. An agent query is kept when its object
  query (same index) is matched, as the motion loss does. Needs batches with targets (the train
  split, as ``build-dictionary`` reads it).

Clustering:
  backend            sklearn (default) | faiss (optional, k-means and k-means++ only).
  n_init             restarts of K-means; 0 = scikit-learn's "auto" rule (1 run for k-means++,
                     10 for random init), so plain K-means is not judged on one unlucky start.
  max_iter           Lloyd iterations (scikit-learn's default 300).
  minibatch_threshold  sets with more rows than this are clustered with MiniBatchKMeans,
                     streamed from disk in blocks (bounded memory); below it the whole set is
                     loaded and clustered with KMeans. 200 000 rows x 256 dims = 200 MB.
  minibatch_size     rows per ``partial_fit`` call.
  minibatch_block_rows rows read from disk at once; batches are shuffled within a block and
                     blocks are visited in a random order each epoch (queries of one sample are
                     contiguous on disk, so this keeps a batch from being one scene).
  minibatch_epochs   passes over the streamed set.
  minibatch_init_rows the streamed pass starts from a full K-means (with the chosen init) on a
                     random subsample of this many rows, so k-means++ vs random init still
                     means what it means in the ablation.
  kmedoids_subsample FasterPAM needs the full pairwise-distance matrix (n^2 floats), so it runs
                     on a uniform random subsample of this many rows (5000 -> 100 MB float32);
                     the medoids are rows of that subsample.
  faiss_max_rows     faiss needs its training set in memory; it trains on a uniform random
                     subsample of at most this many rows.
  faiss_niter        Lloyd iterations for faiss: 25, faiss's own default (faiss has no
                     convergence test and always runs them all).

Collection spill:
  spill_rows         rows buffered per query set before they are appended to the spill file
                     in ``work_dir`` (bounds memory during the forward pass).
  keep_embeddings    keep the spilled embeddings after clustering (for t-SNE plots).

Module initial values:
  lam_init           PDM's lambda starts at 1.0 for every class, so L_final = L_obs - L_bias
                     reads as the formula with no preferred scaling; the learned value sets it.
  b_proto_init_std   PDM's B_proto ~ N(0, 0.01^2): L_bias starts near zero, so the heads start
                     as the baseline's, yet not exactly zero, so lambda gets a gradient from
                     the first step (with B_proto = 0 it would get none).
  num_heads          IDM's cross-attention heads: 8, as every attention of VAD-tiny. The
                     embedding width must be divisible by it.
  idm_hidden         width of the gate MLP's hidden layer; None = the embedding width D
                     (MLP 2D -> D -> D).
  gate_bias_init     bias of the gate's last layer: 0.0, so G starts at 0.5 where the sigmoid
                     is steepest and the gate can open or close equally fast.
  idm_dropout        attention dropout in IDM's cross-attention: 0.0 (the paper names none).
"""

from __future__ import annotations

from dataclasses import dataclass

from causalvad.errors import ConfigError

MODES = ("none", "pdm", "idm", "both")
ALGORITHMS = ("kmeans++", "kmeans", "kmedoids")
BACKENDS = ("sklearn", "faiss")
COLLECT = ("all", "confident", "matched")


@dataclass
class SCISConfig:
    mode: str = "none"
    k: tuple[int, int, int] = (10, 3, 6)
    algorithm: str = "kmeans++"
    seed: int = 0
    backend: str = "sklearn"

    collect: str = "all"
    object_threshold: float = 0.5
    map_threshold: float = 0.5
    agent_threshold: float = 0.5

    n_init: int = 0
    max_iter: int = 300
    minibatch_threshold: int = 200_000
    minibatch_size: int = 4096
    minibatch_block_rows: int = 65_536
    minibatch_epochs: int = 3
    minibatch_init_rows: int = 20_000
    kmedoids_subsample: int = 5000
    faiss_max_rows: int = 1_000_000
    faiss_niter: int = 25

    spill_rows: int = 65_536
    keep_embeddings: bool = False

    lam_init: float = 1.0
    b_proto_init_std: float = 0.01
    num_heads: int = 8
    idm_hidden: int | None = None
    gate_bias_init: float = 0.0
    idm_dropout: float = 0.0

    def __post_init__(self):
        self.k = tuple(int(v) for v in self.k)
        if self.mode not in MODES:
            raise ConfigError(f"config key 'scis.mode' is {self.mode!r}; expected one of {', '.join(MODES)}")
        if len(self.k) != 3 or any(v < 1 for v in self.k):
            raise ConfigError(f"config key 'scis.k' is {list(self.k)}; expected three positive sizes [k_o, k_m, k_a]")
        if self.algorithm not in ALGORITHMS:
            raise ConfigError(f"config key 'scis.algorithm' is {self.algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"config key 'scis.backend' is {self.backend!r}; expected one of {', '.join(BACKENDS)}")
        if self.backend == "faiss" and self.algorithm == "kmedoids":
            raise ConfigError("config key 'scis.backend' is 'faiss', which has no k-medoids; use backend sklearn for algorithm kmedoids")
        if self.collect not in COLLECT:
            raise ConfigError(f"config key 'scis.collect' is {self.collect!r}; expected one of {', '.join(COLLECT)}")
        for name in ("object_threshold", "map_threshold", "agent_threshold"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"config key 'scis.{name}' is {value}; expected a probability in [0, 1]")
        for name in ("max_iter", "minibatch_threshold", "minibatch_size", "minibatch_block_rows",
                     "minibatch_epochs", "minibatch_init_rows", "kmedoids_subsample", "faiss_max_rows", "faiss_niter",
                     "spill_rows", "num_heads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"config key 'scis.{name}' is {getattr(self, name)}; expected a positive integer")
        if self.n_init < 0:
            raise ConfigError(f"config key 'scis.n_init' is {self.n_init}; expected 0 (auto) or a positive integer")
        if self.idm_hidden is not None and self.idm_hidden < 1:
            raise ConfigError(f"config key 'scis.idm_hidden' is {self.idm_hidden}; expected a positive integer or null (= embedding width)")

    @property
    def dictionary_tag(self) -> str:
        """The dictionary's part of its file names: sizes, algorithm and, unless it is ``all``, the
        collection rule, e.g. ``k10-3-6-kmeans++`` or ``k10-3-6-kmeans++-confident`` (so two rules
        never share a cached file, and dictionaries named before the rule existed keep their names)."""
        rule = "" if self.collect == "all" else f"-{self.collect}"
        return f"k{'-'.join(map(str, self.k))}-{self.algorithm}{rule}"

    @property
    def uses_pdm(self) -> bool:
        return self.mode in ("pdm", "both")

    @property
    def uses_idm(self) -> bool:
        return self.mode in ("idm", "both")
