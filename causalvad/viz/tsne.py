"""t-SNE of the final ego queries, one panel per method, points coloured by command.

Choices: perplexity min(30, (n-1)/3); PCA init; ``max_iter`` 500 (enough for a stable layout at
these sizes and about twice as fast as sklearn's 1000); one thread (see ``tsne_embedding``); the
same deterministic subsample of frames for every method. Each panel's title carries the
silhouette score of the command labels on the raw queries (cosine distance), a number to read
beside the picture.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
from threadpoolctl import threadpool_limits

from causalvad.geometry import COMMANDS
from causalvad.viz.style import COMMAND_COLORS, check_png_path, checked_array, new_figure, save_figure


def tsne_embedding(features: np.ndarray, seed: int = 0, max_iter: int = 500) -> np.ndarray:
    """(n, D) -> (n, 2) t-SNE (sklearn, PCA init, perplexity min(30, (n-1)/3)); deterministic per seed.

    Runs on one thread: sklearn's Barnes-Hut gradient is OpenMP-parallel, and on a small shared
    machine its thread barriers stall behind other processes (measured on 2 busy cores: 13-22 s
    with the default threads against 0.9-1.8 s with one, 500 x 256 points)."""
    from sklearn.manifold import TSNE  # heavy: scikit-learn

    n = len(features)
    perplexity = min(30.0, max(1.0, (n - 1) / 3.0))
    tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed, max_iter=max_iter,
                learning_rate="auto")
    with threadpool_limits(limits=1):
        return tsne.fit_transform(np.asarray(features, dtype=np.float64))


def plot_tsne(ego_queries: Mapping[str, np.ndarray], commands, path, seed: int = 0, max_points: int = 2000,
              max_iter: int = 500) -> Path:
    """t-SNE of the final ego queries, one panel per method, points coloured by command.

    ego_queries: method -> (N, D) (the predictions file's ``ego_query``; every method over the same
    N frames in the same order); commands (N,) int, 0 right, 1 left, 2 straight. When N >
    max_points the same ``max_points`` frames (drawn with ``seed``) are used for every method.
    """
    from sklearn.metrics import silhouette_score  # heavy: scikit-learn

    path = check_png_path(path)
    where = f"plot_tsne({path.name})"
    if not ego_queries:
        raise ValueError(f"{where}: ego_queries is empty, expected at least one method")
    command_array = np.asarray(commands)
    if command_array.ndim != 1 or not np.issubdtype(command_array.dtype, np.integer):
        raise ValueError(f"{where}: commands has shape {command_array.shape} dtype {command_array.dtype}, expected (N,) int")
    if ((command_array < 0) | (command_array >= len(COMMANDS))).any():
        raise ValueError(f"{where}: commands hold values outside 0..{len(COMMANDS) - 1}")
    n = len(command_array)
    if n < 4:
        raise ValueError(f"{where}: {n} frames, expected at least 4 for a t-SNE")
    if max_points < 4:
        raise ValueError(f"{where}: max_points is {max_points}, expected at least 4")
    queries = {name: checked_array(q, f"ego_queries[{name!r}]", (n, None), where) for name, q in ego_queries.items()}

    keep = np.arange(n)
    if n > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))
    labels = command_array[keep]

    fig = new_figure(4.2 * len(queries), 4.4)
    axes = fig.subplots(1, len(queries), squeeze=False)[0]
    for ax, (name, q) in zip(axes, queries.items()):
        points = tsne_embedding(q[keep], seed=seed, max_iter=max_iter)
        # Straight frames dominate the data; draw them first so the turns stay visible on top.
        for command in (2, 1, 0):
            chosen = labels == command
            if chosen.any():
                ax.scatter(points[chosen, 0], points[chosen, 1], s=6, color=COMMAND_COLORS[COMMANDS[command]],
                           label=f"{COMMANDS[command]} ({int(chosen.sum())})", alpha=0.8, linewidths=0)
        heading = name
        if len(np.unique(labels)) >= 2 and len(np.unique(labels)) < len(labels):
            with threadpool_limits(limits=1):
                score = silhouette_score(q[keep], labels, metric="cosine")
            heading += f"\nsilhouette by command (cosine): {score:.2f}"
        ax.set_title(heading, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=7, markerscale=2, loc="best")
    fig.suptitle(f"t-SNE of final ego queries ({len(keep)} frames, seed {seed})", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
