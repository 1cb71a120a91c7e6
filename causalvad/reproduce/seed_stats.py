"""Mean ± std over seeds: the cells of every `causalvad reproduce` table.

A cell holds ``(mean, std)`` (std with ddof 1; 0.0 for one seed; NaN, NaN when no seed has a
value, and a seed's None is left out). ``split_std`` turns a table of such cells into the two
tables tables.json writes side by side (the means, and ``std``).
"""

from __future__ import annotations

import numpy as np

HORIZONS = ("1s", "2s", "3s", "avg")


def mean_std(values: list[float]) -> tuple[float, float]:
    arr = np.array([v for v in values if v is not None], dtype=np.float64)
    if arr.size == 0:
        return float("nan"), float("nan")
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def planning_cell(results: list[dict], block: str = "planning") -> dict:
    """{L2, collision: {1s, 2s, 3s, avg: (mean, std)}} over the per-seed METRICS dicts ``results``."""
    cell = {}
    for metric in ("L2", "collision"):
        cell[metric] = {h: mean_std([r[block][metric][h] if r.get(block) else None for r in results]) for h in HORIZONS}
    return cell


def split_std(table: dict) -> tuple[dict, dict]:
    """{... (mean, std) ...} -> ({... mean ...}, {... std ...})."""
    if isinstance(table, tuple):
        return table[0], table[1]
    if isinstance(table, dict):
        means, stds = {}, {}
        for k, v in table.items():
            means[k], stds[k] = split_std(v)
        return means, stds
    return table, None
