"""Training curves (from log.jsonl) and robustness bars (metric by condition, one bar per method).

Choices: ``plot_training_curves`` draws one panel per key in ``keys`` present in any log; steps
sorted, the last record of a repeated step wins (a resumed run); a final line without its
newline is a record still being written and is skipped; losses on a log y axis when all are
positive, labelled in plain numbers. ``plot_robustness`` draws grouped bars, conditions in
first-seen order; a missing or NaN value is left empty and marked "n/a" (e.g. a baseline a suite
does not apply to); a bar that would squash the rest is clipped and marked with its true value
(``viz.axes``). Legends stand beside the axes, never over the data.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from causalvad.viz.axes import (
    bar_cap,
    clipped,
    legend_beside,
    mark_clipped,
    readable_log_axis,
    wrap_title,
)
from causalvad.viz.style import check_png_path, method_color, new_figure, save_figure


def read_log(path) -> list[dict]:
    """The records of a training log.jsonl, in file order. A final line without its newline is a
    record still being written and is skipped; any other bad line raises ValueError naming it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"training log {str(path)!r}: no such file")
    text = path.read_text()
    lines = text.split("\n")
    records = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            if number == len(lines) and not text.endswith("\n"):
                break
            raise ValueError(f"training log {str(path)!r} line {number}: not JSON ({e.msg})") from None
        if not isinstance(record, dict) or not isinstance(record.get("step"), (int, float)):
            raise ValueError(f"training log {str(path)!r} line {number}: expected an object with a numeric 'step'")
        records.append(record)
    return records


def _series(records: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``key``, sorted by step; the last record of a repeated step wins."""
    by_step = {}
    for record in records:
        value = record.get(key)
        if isinstance(value, (int, float)) and math.isfinite(value):
            by_step[record["step"]] = float(value)
    steps = np.array(sorted(by_step), dtype=np.float64)
    return steps, np.array([by_step[s] for s in sorted(by_step)], dtype=np.float64)


def plot_training_curves(logs: Mapping[str, str | os.PathLike], path,
                         keys: Sequence[str] = ("loss/total", "val/plan_l2")) -> Path:
    """One panel per key in ``keys`` that some log holds, one line per run, against step.

    logs: run name -> path of its log.jsonl (records with "step" and "loss/..." or "val/..." keys).
    """
    path = check_png_path(path)
    where = f"plot_training_curves({path.name})"
    if not logs:
        raise ValueError(f"{where}: logs is empty, expected at least one run")
    runs = {name: read_log(log) for name, log in logs.items()}
    present = [key for key in keys if any(_series(records, key)[0].size for records in runs.values())]
    if not present:
        raise ValueError(f"{where}: none of the logs {[str(p) for p in logs.values()]} holds any of the keys {list(keys)}")

    fig = new_figure(4.6 * len(present), 3.6)
    axes = fig.subplots(1, len(present), squeeze=False)[0]
    names = list(runs)
    for ax, key in zip(axes, present):
        all_values = []
        for name, records in runs.items():
            steps, values = _series(records, key)
            if steps.size:
                ax.plot(steps, values, color=method_color(name, names), lw=1.4, label=name,
                        marker="o" if steps.size <= 30 else None, ms=3)
                all_values.append(values)
        if all_values and np.concatenate(all_values).min() > 0 and key.startswith("loss/"):
            ax.set_yscale("log")
            readable_log_axis(ax)  # plain 2, 5, 10, 20 labels, never "3.8x10^1"
        ax.set_title(wrap_title(key), fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.set_ylabel(key + (" (m)" if key == "val/plan_l2" else ""), fontsize=8)
        ax.tick_params(which="both", labelsize=7)  # after set_yscale, so the log axis' minor labels match
        ax.grid(True, lw=0.3, alpha=0.5)
    legend_beside(axes[-1])  # one legend, right of the last panel: the runs are the same in every panel
    fig.tight_layout()
    return save_figure(fig, path)


def plot_robustness(table: Mapping[str, Mapping[str, float]], path, xlabel: str, ylabel: str, title: str = "") -> Path:
    """Grouped bars of one metric: conditions on x, one bar per method, the value written on top.

    table: method -> condition -> value, e.g. {"VAD": {"x0.0": 1.2, "x0.5": 0.9}, "CausalVAD": {...}}.
    Conditions keep their first-seen order; a missing or NaN value leaves its bar out, marked "n/a".
    A bar more than 5x the median bar (``viz.axes.bar_cap``) is clipped and carries its true value.
    """
    path = check_png_path(path)
    fig = new_figure(1.0, 1.0)
    robustness_axes(fig, table, xlabel, ylabel, title, where=f"plot_robustness({path.name})")
    return save_figure(fig, path)


def robustness_axes(fig, table: Mapping[str, Mapping[str, float]], xlabel: str, ylabel: str, title: str = "",
                    where: str = "plot_robustness"):
    """Draw ``plot_robustness``' bars on ``fig`` (resized to fit) and return its axes."""
    if not table:
        raise ValueError(f"{where}: table is empty, expected method -> condition -> value")
    conditions: list[str] = []
    for method, row in table.items():
        if not isinstance(row, Mapping):
            raise ValueError(f"{where}: table[{method!r}] is {type(row).__name__}, expected a mapping condition -> value")
        for condition, value in row.items():
            if value is not None and not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"{where}: table[{method!r}][{condition!r}] is {value!r}, expected a number")
            if condition not in conditions:
                conditions.append(condition)
    if not conditions:
        raise ValueError(f"{where}: no method has any condition")

    methods = list(table)
    width = 0.8 / len(methods)
    fig.set_size_inches(max(4.0, 1.0 + 0.5 * len(conditions) * len(methods)) + 1.2, 3.6)  # + the legend beside
    ax = fig.subplots()
    centres = np.arange(len(conditions), dtype=np.float64)
    every = [table[m].get(c) for m in methods for c in conditions]
    cap = bar_cap([np.nan if v is None else float(v) for v in every])
    for k, method in enumerate(methods):
        offsets = centres - 0.4 + width * (k + 0.5)
        values = [table[method].get(c) for c in conditions]
        heights = np.array([np.nan if v is None else float(v) for v in values])
        finite = np.isfinite(heights)
        drawn = clipped(heights[finite], cap)
        bars = ax.bar(offsets[finite], drawn, width=width * 0.95, color=method_color(method, methods), label=method)
        ax.bar_label(bars, labels=[f"{h:.2f}" if d == h else "" for h, d in zip(heights[finite], drawn)], fontsize=6, padding=1)
        mark_clipped(ax, offsets[finite], heights[finite], cap)
        for x in offsets[~finite]:
            ax.text(x, 0.0, "n/a", ha="center", va="bottom", fontsize=6, color="0.4")
    ax.set_xticks(centres, conditions, fontsize=8)
    ax.set_xlim(-0.5, len(conditions) - 0.5)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(axis="y", labelsize=7)
    ax.margins(y=0.15)
    if cap is not None:
        ax.set_ylim(0, cap * 1.25)
        ax.set_ylabel(f"{ylabel} (clipped at {cap:.2f}: ▲ true value)", fontsize=8)
    ax.grid(True, axis="y", lw=0.3, alpha=0.5)
    legend_beside(ax)
    if title:
        ax.set_title(wrap_title(title), fontsize=9)
    fig.tight_layout()
    return ax
