"""The report's BEV figures: plans beside the expert's future, and the ego query's attention.

The report's other figures are ``viz.tsne`` (ego queries by command) and ``viz.curves`` (training
curves, robustness bars); all share ``viz.style``. Every function is pure (it reads only its
arguments), draws on its own Agg ``Figure``, writes one PNG atomically and returns the path written.

Frame (``causalvad.geometry``): ego at t=0, x to the right, y forward, metres; the BEV panels
show the perception range x in [-15, 15], y in [-30, 30] with equal aspect.

Inputs come from ``DrivingSample`` (ground truth) and the predictions file of
``causalvad.engine.inference`` (``plan`` (N,6,2), ``det_boxes`` (N,Q,7), ``det_scores`` (N,Q),
``map_polylines`` (N,M,20,2), ``ego_query`` (N,D), ``ego_agent_attention`` (N,Q),
``ego_map_attention`` (N,M)); callers pass one frame's slice where a function draws one frame.

Choices (not given by the paper; each is a keyword argument where it matters):
- Colours: each method's from ``viz.style.method_color``. Map: divider orange, ped_crossing blue, boundary green. Boxes by class group: vehicle
  (car, truck, construction_vehicle, bus, trailer) red, two-wheeler (motorcycle, bicycle)
  magenta, pedestrian purple, static (barrier, traffic_cone) brown.
- The ego box is drawn 4.084 m x 1.85 m (VAD's collision-metric ego size) centred at the origin,
  heading +y.
- plot_plans: ``layout="side_by_side"`` (default) draws one row per scene and one panel per
  method, each with the expert future and that method's plan; ``layout="overlay"`` draws one
  panel per scene with every plan. Each plan's legend entry carries its L2 to the expert (mean
  over valid steps, metres); the legend stands below its panel, titles are wrapped.
- plot_attention: a predicted box is drawn when its score >= ``min_score`` (0.2) or its weight is
  among the ``top_k`` (5) largest; fill opacity and colour are weight / max weight.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from causalvad.data.sample import DrivingSample
from causalvad.geometry import (
    COMMANDS,
    DETECTION_CLASSES,
    FUTURE_STEPS,
    MAP_CLASSES,
    MAP_POINTS,
    X_MAX,
    X_MIN,
    Y_MAX,
    Y_MIN,
)
from causalvad.geometry import box_corners as geometry_box_corners
from causalvad.viz.axes import wrap_title
from causalvad.viz.style import METHOD_COLORS, check_png_path, checked_array, method_color, new_figure, save_figure

EGO_LENGTH_M, EGO_WIDTH_M = 4.084, 1.85
MAP_COLORS = ("tab:orange", "tab:blue", "tab:green")  # MAP_CLASSES order
BOX_GROUPS = {
    "vehicle": ("car", "truck", "construction_vehicle", "bus", "trailer"),
    "two-wheeler": ("motorcycle", "bicycle"),
    "pedestrian": ("pedestrian",),
    "static": ("barrier", "traffic_cone"),
}
BOX_GROUP_COLORS = {"vehicle": "tab:red", "two-wheeler": "tab:pink", "pedestrian": "tab:purple", "static": "tab:brown"}
_LABEL_BOX = dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="none", alpha=0.8)


# ----------------------------------------------------------------------------------- helpers

def _box_group(label: int) -> str:
    name = DETECTION_CLASSES[int(label)] if 0 <= int(label) < len(DETECTION_CLASSES) else "car"
    return next(group for group, names in BOX_GROUPS.items() if name in names)


def box_corners(box: np.ndarray) -> np.ndarray:
    """(4,2) BEV corners (m) of a box (x, y, z, w, l, h, yaw): l along the heading, yaw from +x CCW."""
    box = np.asarray(box, dtype=np.float64)
    return geometry_box_corners(box[:2], box[6], box[3], box[4])


def _setup_bev(ax) -> None:
    ax.set_xlim(X_MIN, X_MAX)
    ax.set_ylim(Y_MIN, Y_MAX)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3, alpha=0.4)


def _draw_ego(ax) -> None:
    ego = np.array([0.0, 0.0, 0.0, EGO_WIDTH_M, EGO_LENGTH_M, 1.5, math.pi / 2])
    ax.add_patch(Polygon(box_corners(ego), closed=True, facecolor="gold", edgecolor="black", lw=0.8, zorder=5))


def _draw_scene(ax, sample: DrivingSample, faint: bool = False) -> None:
    """GT map polylines by class, GT boxes by class group, agent futures as thin lines."""
    alpha = 0.35 if faint else 0.9
    polylines = np.asarray(sample.map_polylines, dtype=np.float64)
    for line, label in zip(polylines, np.asarray(sample.map_labels)):
        color = MAP_COLORS[int(label)] if 0 <= int(label) < len(MAP_COLORS) else "0.5"
        ax.plot(line[:, 0], line[:, 1], color=color, lw=1.0, alpha=alpha, zorder=1)
    boxes = np.asarray(sample.boxes, dtype=np.float64)
    futures = np.asarray(sample.agent_future, dtype=np.float64)
    masks = np.asarray(sample.agent_future_mask, dtype=bool)
    for box, label, future, mask in zip(boxes, np.asarray(sample.labels), futures, masks):
        color = BOX_GROUP_COLORS[_box_group(label)]
        ax.add_patch(Polygon(box_corners(box), closed=True, facecolor=color, edgecolor=color,
                             alpha=0.45 * alpha / 0.9, lw=0.8, zorder=2))
        if mask.any():
            track = np.concatenate([box[None, :2], future[mask]], axis=0)
            ax.plot(track[:, 0], track[:, 1], color=color, lw=0.6, alpha=alpha, zorder=2)


def _draw_trajectory(ax, xy: np.ndarray, color: str, label: str, dashed: bool = False) -> None:
    """A plan or expert future from the ego origin, a marker per 0.5 s step."""
    track = np.concatenate([np.zeros((1, 2)), xy], axis=0)
    # The dashed expert goes on top so a plan lying on it does not hide it.
    ax.plot(track[:, 0], track[:, 1], color=color, lw=2.0 if not dashed else 1.4, ls="--" if dashed else "-",
            marker="o", ms=3 if not dashed else 2.5, label=label, zorder=7 if dashed else 6)


def _scene_legend_handles() -> list:
    handles = [Line2D([], [], color=c, lw=1.5, label=name) for name, c in zip(MAP_CLASSES, MAP_COLORS)]
    handles += [Patch(facecolor=c, alpha=0.5, label=g) for g, c in BOX_GROUP_COLORS.items()]
    return handles


def _command_name(command: int) -> str:
    return COMMANDS[int(command)] if 0 <= int(command) < len(COMMANDS) else f"command {command}"


# ----------------------------------------------------------------------------------- plans

def mean_l2_to_expert(plan: np.ndarray, ego_future: np.ndarray, ego_future_mask: np.ndarray) -> float:
    """Mean over the valid steps of the distance (m) between plan (6,2) and expert (6,2); NaN if none valid.
    (A legend label only; the report's L2 metric is causalvad.eval's.)"""
    valid = np.asarray(ego_future_mask, dtype=bool)
    if not valid.any():
        return float("nan")
    return float(np.linalg.norm(np.asarray(plan)[valid] - np.asarray(ego_future)[valid], axis=-1).mean())


def plot_plans(samples: Sequence[DrivingSample], plans: Mapping[str, np.ndarray], path,
               titles: Sequence[str] | None = None, layout: str = "side_by_side") -> Path:
    """BEV of a few scenes with the expert future and each method's plan.

    samples: S scenes; plans: method name -> (S, 6, 2) ego-frame positions (m) at 0.5 ... 3.0 s,
    row i planned for samples[i]; titles: S strings (e.g. the counterfactual suite) or None.
    layout "side_by_side": S rows x len(plans) panels, each the expert and one method;
    "overlay": S rows x 1 panel with every method. The expert draws only its valid steps
    (ego_future_mask); the command is in each row's title.
    """
    path = check_png_path(path)
    where = f"plot_plans({path.name})"
    samples = list(samples)
    if not samples:
        raise ValueError(f"{where}: samples is empty, expected at least one scene")
    if not plans:
        raise ValueError(f"{where}: plans is empty, expected at least one method")
    if layout not in ("side_by_side", "overlay"):
        raise ValueError(f"{where}: layout is {layout!r}, expected 'side_by_side' or 'overlay'")
    if titles is not None and len(titles) != len(samples):
        raise ValueError(f"{where}: {len(titles)} titles for {len(samples)} samples, expected one per sample")
    arrays = {name: checked_array(plan, f"plans[{name!r}]", (len(samples), FUTURE_STEPS, 2), where) for name, plan in plans.items()}
    methods = list(arrays)

    columns = len(methods) if layout == "side_by_side" else 1
    fig = new_figure(max(3.6, 2.6 * columns + 0.4), 5.0 * len(samples) + 0.7)
    axes = fig.subplots(len(samples), columns, squeeze=False)
    for row, sample in enumerate(samples):
        expert = np.asarray(sample.ego_future, dtype=np.float64)[np.asarray(sample.ego_future_mask, dtype=bool)]
        groups = [[m] for m in methods] if layout == "side_by_side" else [methods]
        for col, group in enumerate(groups):
            ax = axes[row, col]
            _setup_bev(ax)
            _draw_scene(ax, sample)
            _draw_ego(ax)
            _draw_trajectory(ax, expert, METHOD_COLORS["expert"], "expert", dashed=True)
            for name in group:
                plan = arrays[name][row]
                l2 = mean_l2_to_expert(plan, sample.ego_future, sample.ego_future_mask)
                _draw_trajectory(ax, plan, method_color(name, methods), f"{name} (L2 {l2:.2f} m)")
            below = -0.13 if row == len(samples) - 1 else -0.07  # under the tick labels (and the x label), off the scene
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, below), fontsize=6, frameon=False)
            heading = titles[row] if titles is not None else sample.token
            if layout == "side_by_side":  # the scene's name on its first panel, the method on each
                heading = f"{heading} | {group[0]}" if col == 0 else group[0]
            ax.set_title(wrap_title(f"{heading}\ncommand: {_command_name(sample.command)}", 34), fontsize=8)
            if row == len(samples) - 1:
                ax.set_xlabel("x (m, right)", fontsize=7)
            if col == 0:
                ax.set_ylabel("y (m, forward)", fontsize=7)
    fig.legend(handles=_scene_legend_handles(), loc="lower center", ncol=4 if columns > 1 else 3, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.6 / fig.get_figheight(), 1, 1))
    return save_figure(fig, path)


# ----------------------------------------------------------------------------------- attention

def plot_attention(sample: DrivingSample, ego_agent_attention, det_boxes, det_scores, ego_map_attention,
                   map_polylines, path, title: str = "", min_score: float = 0.2, top_k: int = 5) -> Path:
    """The ego query's attention over predicted agents and map elements, on one frame's BEV.

    sample: the frame (its GT map and boxes drawn faintly, its expert future dashed);
    ego_agent_attention (Q,) weights over agent queries, det_boxes (Q,7) x, y, z, w, l, h, yaw (m,
    rad), det_scores (Q,); ego_map_attention (M,) weights over map queries, map_polylines (M,20,2) m.
    Left panel: boxes shaded by weight (Reds); right panel: polylines shaded and thickened by
    weight (Blues); the 3 strongest of each are annotated with their weight.
    """
    path = check_png_path(path)
    where = f"plot_attention({path.name})"
    agent_w = checked_array(ego_agent_attention, "ego_agent_attention", (None,), where)
    q = len(agent_w)
    boxes = checked_array(det_boxes, "det_boxes", (q, 7), where)
    scores = checked_array(det_scores, "det_scores", (q,), where)
    map_w = checked_array(ego_map_attention, "ego_map_attention", (None,), where)
    lines = checked_array(map_polylines, "map_polylines", (len(map_w), MAP_POINTS, 2), where)
    if (agent_w < 0).any() or (map_w < 0).any():
        raise ValueError(f"{where}: attention weights must be >= 0")

    fig = new_figure(6.4, 6.4)
    ax_agent, ax_map = fig.subplots(1, 2)
    for ax, name in ((ax_agent, "ego -> agents"), (ax_map, "ego -> map")):
        _setup_bev(ax)
        _draw_scene(ax, sample, faint=True)
        _draw_ego(ax)
        expert = np.asarray(sample.ego_future, dtype=np.float64)[np.asarray(sample.ego_future_mask, dtype=bool)]
        _draw_trajectory(ax, expert, METHOD_COLORS["expert"], "expert", dashed=True)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (m, right)", fontsize=7)
    ax_agent.set_ylabel("y (m, forward)", fontsize=7)

    agent_cmap, map_cmap = matplotlib.colormaps["Reds"], matplotlib.colormaps["Blues"]
    agent_norm = Normalize(0.0, float(agent_w.max()) if q and agent_w.max() > 0 else 1.0)
    map_norm = Normalize(0.0, float(map_w.max()) if len(map_w) and map_w.max() > 0 else 1.0)

    ranked = np.argsort(-agent_w, kind="stable")
    shown = set(np.flatnonzero(scores >= min_score).tolist()) | set(ranked[:top_k].tolist())
    for i in sorted(shown, key=lambda i: agent_w[i]):  # strongest drawn last, on top
        level = agent_norm(agent_w[i])
        ax_agent.add_patch(Polygon(box_corners(boxes[i]), closed=True, facecolor=agent_cmap(0.25 + 0.75 * level),
                                   edgecolor=agent_cmap(0.4 + 0.6 * level), alpha=0.25 + 0.75 * level, lw=1.0, zorder=4))
    for i in ranked[:3]:
        if q and agent_w[i] > 0:
            ax_agent.annotate(f"{agent_w[i]:.2f}", boxes[i, :2], fontsize=6, zorder=7, xytext=(4, 4),
                              textcoords="offset points", bbox=_LABEL_BOX)

    order = np.argsort(map_w, kind="stable")  # weakest first, strongest on top
    if len(map_w):
        segments = LineCollection([lines[i] for i in order], colors=[map_cmap(0.2 + 0.8 * map_norm(map_w[i])) for i in order],
                                  linewidths=[0.8 + 3.2 * map_norm(map_w[i]) for i in order], zorder=4)
        ax_map.add_collection(segments)
        for i in order[::-1][:3]:
            if map_w[i] > 0:  # labelled at the point farthest from the ego, clear of the ego box and plan
                far = lines[i, int(np.argmax(np.linalg.norm(lines[i], axis=-1)))]
                ax_map.annotate(f"{map_w[i]:.2f}", np.clip(far, [X_MIN + 1, Y_MIN + 2], [X_MAX - 3, Y_MAX - 2]),
                                fontsize=6, zorder=7, bbox=_LABEL_BOX)

    for ax, norm, cmap in ((ax_agent, agent_norm, agent_cmap), (ax_map, map_norm, map_cmap)):
        bar = fig.colorbar(ScalarMappable(norm, cmap), ax=ax, orientation="horizontal", fraction=0.04, pad=0.08)
        bar.set_label("attention weight", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    heading = title or sample.token
    fig.suptitle(wrap_title(f"{heading} | command: {_command_name(sample.command)}", 70), fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
