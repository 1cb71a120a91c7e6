"""Readable axes for every report figure: plain log-axis labels, bars clipped (and marked) where
one would squash the rest, titles wrapped so they are not cut, legends beside the data.

* ``readable_log_axis``: a log axis labelled 0.5, 1, 2, 5, 10, 20, 50 ... in plain numbers
  (matplotlib's default writes minor ticks as "3.8×10¹").
* ``bar_cap``: the height above which a bar is clipped: ``CLIP_FACTOR`` (5) times the median
  bar, when at least 3 bars are drawn and the tallest exceeds it; else None (nothing clipped).
  The median, not the next tallest, so that two tall bars of one category are clipped too.
* ``mark_clipped``: writes the true value over each clipped bar, with an arrow, so a clipped bar
  is never read as its drawn height.
* ``wrap_title``: a title broken into lines of at most ``width`` characters.
* ``legend_beside``: the axes' legend outside it, to the right (never over the data).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator

CLIP_FACTOR = 5.0  # a bar taller than 5x the median bar is clipped to that height


def plain_number(value: float, _pos=None) -> str:
    """A tick label without exponent: 38 -> '38', 0.05 -> '0.05', 2e4 -> '20000'."""
    if value == 0 or not np.isfinite(value):
        return "0" if value == 0 else ""
    return f"{value:.6g}" if 1e-4 <= abs(value) < 1e6 else f"{value:.0e}"


def readable_log_axis(ax, axis: str = "y") -> None:
    """Put plain labels on a log ``axis`` of ``ax``: majors at the decades, minors at 2x and 5x."""
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(LogLocator(base=10.0))
    target.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
    target.set_major_formatter(FuncFormatter(plain_number))
    target.set_minor_formatter(FuncFormatter(plain_number))


def bar_cap(heights: Sequence[float], factor: float = CLIP_FACTOR) -> float | None:
    """The height to clip bars at (see the module doc); None when no bar squashes the rest.
    Heights: any finite numbers (NaN ignored); only positive ones count."""
    values = np.asarray([h for h in heights if h is not None and np.isfinite(h) and h > 0], dtype=np.float64)
    if values.size < 3:
        return None
    cap = factor * float(np.median(values))
    return cap if values.max() > cap else None


def clipped(heights: Sequence[float], cap: float | None) -> np.ndarray:
    """``heights`` as drawn: at most ``cap`` (unchanged when cap is None)."""
    array = np.asarray(heights, dtype=np.float64)
    return array if cap is None else np.minimum(array, cap)


def mark_clipped(ax, xs: Sequence[float], heights: Sequence[float], cap: float | None, digits: int = 2) -> int:
    """Label every bar of ``heights`` above ``cap`` with its true value ('▲ 38.20') at the cap, and
    leave head room; returns how many were marked."""
    if cap is None:
        return 0
    marked = 0
    for x, h in zip(xs, heights):
        if h is not None and np.isfinite(h) and h > cap:
            ax.text(x, cap, f"▲ {h:.{digits}f}", ha="center", va="bottom", fontsize=6, color="0.15",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "0.5", "lw": 0.5})
            marked += 1
    if marked:
        ax.set_ylim(top=cap * 1.25)
    return marked


def wrap_title(text: str, width: int = 48) -> str:
    """``text`` with each of its lines wrapped at ``width`` characters (long tokens kept whole)."""
    return "\n".join(textwrap.fill(line, width, break_long_words=False) or line for line in str(text).split("\n"))


def legend_beside(ax, fontsize: int = 7) -> None:
    """The legend of ``ax`` outside the axes, on the right, upper corner."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
