"""The audit figure: three panels of grouped bars, one bar per planner with its interval.

  causal response error (m)   per causal intervention (ideal 0)
  spurious sensitivity (m)    per spurious intervention (ideal 0)
  balanced event score        per split: val and the counterfactual suites (ideal 1)

Input is ``compare_audits``' result (one audit of one planner is a comparison of one). Bars are the
planners' means over seeds, whiskers their bootstrap intervals; a planner without the metric gets
no bar. In the two metre panels a bar more than 5x the median bar is clipped and carries its true
value (``viz.axes``); the legend stands below the panels. Drawn on its own Agg ``Figure`` (no
pyplot state) and written atomically as PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from causalvad.atomic import atomic_path
from causalvad.viz.axes import bar_cap, clipped, mark_clipped, wrap_title
from causalvad.viz.style import method_color

PANELS = (
    ("causal response error (m)", "pairs", "response_error"),
    ("spurious sensitivity (m)", "pairs", "spurious_sensitivity"),
    ("balanced event score", "events", "balanced_event_score"),
)
DPI = 120


def _cells(comparison: dict, head: str, metric: str) -> dict:
    """{category (intervention or split): {planner: cell}} for one panel."""
    out = {}
    for mid, row in comparison["metrics"].items():
        parts = mid.split("/")
        if parts[0] == head and parts[-1] == metric and len(parts) == 3:
            out[parts[1]] = row
    return out


def _panel(ax, title: str, cells: dict, planners: list, clip: bool = True) -> None:
    """One panel's grouped bars; ``clip``: a bar more than 5x the median bar is clipped at that
    height and carries its true value (``viz.axes.bar_cap``), its whisker cut at the cap."""
    ax.set_title(wrap_title(title, 40), fontsize=10)
    if not cells:
        ax.text(0.5, 0.5, "n/a (no pairs or splits)", ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set_xticks([])
        return
    width = 0.8 / max(1, len(planners))
    x = np.arange(len(cells))
    means_all = [c["mean"] for row in cells.values() for c in row.values() if c is not None and c["mean"] is not None]
    cap = bar_cap(means_all) if clip else None
    for j, name in enumerate(planners):
        means, lo, hi, at = [], [], [], []
        for i, row in enumerate(cells.values()):
            cell = row.get(name)
            slot = x[i] + (j - (len(planners) - 1) / 2) * width
            if cell is None or cell["mean"] is None or cell["mean"] != cell["mean"]:
                ax.text(slot, 0.0, "n/a", ha="center", va="bottom", fontsize=7, color="0.4", rotation=90)
                continue
            m = cell["mean"]
            low, high = (m, m) if None in cell["ci"] else cell["ci"]
            means.append(m)
            lo.append(max(0.0, m - low))
            hi.append(max(0.0, high - m))
            at.append(slot)
        if means:
            drawn = clipped(means, cap)
            hi = [h if d == m else 0.0 for h, d, m in zip(hi, drawn, means)]  # a clipped bar's whisker is off the axis
            ax.bar(at, drawn, width * 0.95, yerr=[np.minimum(lo, drawn), hi], capsize=2, label=name,
                   color=method_color(name, planners))
            mark_clipped(ax, at, means, cap, digits=3)
    top = ax.get_ylim()[1]
    ax.set_ylim(0, top if top > 1e-3 else 0.1)  # every panel's metric is >= 0; an all-zero panel still shows its axis
    if cap is not None:
        ax.set_ylim(0, cap * 1.25)
        ax.set_ylabel(f"clipped at {cap:.3f} (▲ true value)", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels(list(cells), rotation=30, ha="right", fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def audit_figure(comparison: dict, path) -> Path:
    """Draw the three panels of ``comparison`` into ``path`` (.png); returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"--figure {path}: expected a file name ending in .png")
    planners = list(comparison["planners"])
    fig = Figure(figsize=(15, 4.5), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(PANELS))
    for ax, (title, head, metric) in zip(axes, PANELS):
        _panel(ax, title, _cells(comparison, head, metric), planners, clip=head == "pairs")  # the score is on 0..1
    axes[-1].set_ylim(0, 1.05)
    handles, labels = axes[-1].get_legend_handles_labels()
    for ax in axes[:-1]:
        if not handles:
            handles, labels = ax.get_legend_handles_labels()
    if handles:  # below the panels, never over a bar
        fig.legend(handles, labels, loc="lower center", ncol=min(len(handles), 6), fontsize=8, frameon=False)
    level = int(round(100 * comparison.get("confidence", 0.95)))
    fig.suptitle(f"causal audit: means over seeds, {level} % bootstrap intervals (reference {comparison['reference']})", fontsize=10)
    rows = -(-len(handles) // 6) if handles else 0
    fig.tight_layout(rect=(0, 0.04 + 0.05 * rows, 1, 0.94))
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return path
