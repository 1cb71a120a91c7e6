"""What every report figure shares: the method colours, an Agg figure, the atomic PNG write,
input checks that name the bad field.

Figures are drawn on their own ``Figure`` with the Agg canvas (no pyplot, so no global state and
no display) and written as one PNG atomically (a temp file in the same folder, then
``os.replace``). A fixed colour per known method (expert black, VAD red, CausalVAD blue,
baselines grey/olive) keeps a method looking the same in every figure; other names take tab10
colours in order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from causalvad.atomic import atomic_path

DPI = 120
METHOD_COLORS = {
    "expert": "black", "VAD": "tab:red", "CausalVAD": "tab:blue",
    "constant-velocity": "tab:gray", "ego-mlp": "tab:olive",
}
_FALLBACK_COLORS = ("tab:green", "tab:orange", "tab:purple", "tab:cyan", "tab:pink", "tab:brown")
COMMAND_COLORS = {"right": "tab:orange", "left": "tab:green", "straight": "0.6"}


def method_color(name: str, order: Sequence[str] = ()) -> str:
    """The fixed colour of a known method; otherwise tab10 by the name's place in ``order``."""
    if name in METHOD_COLORS:
        return METHOD_COLORS[name]
    unknown = [n for n in order if n not in METHOD_COLORS]
    index = unknown.index(name) if name in unknown else 0
    return _FALLBACK_COLORS[index % len(_FALLBACK_COLORS)]


def check_png_path(path) -> Path:
    """``path`` as a Path; ValueError unless it names a .png file."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"figure path {str(path)!r}: expected a file name ending in .png")
    return path


def new_figure(width_in: float, height_in: float) -> Figure:
    """A figure of that size (inches) on its own Agg canvas."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` to ``path`` as PNG via a temp file in the same folder and os.replace."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return path


def checked_array(value, name: str, shape: tuple, where: str) -> np.ndarray:
    """``value`` as finite float64 of ``shape`` (None matches any size); ValueError naming it otherwise."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{where}: {name} has shape {array.shape}, expected {expected}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{where}: {name} holds NaN or inf")
    return array
