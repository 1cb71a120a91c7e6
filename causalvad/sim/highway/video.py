"""GIF / MP4 of a highway-env episode (one frame per re-planning, G frame, a 35 m view around the
ego): lane lines, the other vehicles, the ego box and trail, the plan being tracked (above the
ego), the infractions so far and the running score, with ``sim.video``'s colours, legend and
status line; written through matplotlib's animation writers, atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.atomic import atomic_path
from causalvad.geometry import box_corners
from causalvad.sim.collisions import ego_corners
from causalvad.sim.video import COLOURS, frame_score, legend_handles, status_text

VIEW_M = 35.0
PAINT = {"white": "#999999", "curb": "#333333"}


def write_episode_video(episode, path, fps: int = 4) -> Path:
    """The episode ``episode`` has just driven -> ``path`` (.gif or .mp4)."""
    import matplotlib  # heavy: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: matplotlib
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter  # heavy: matplotlib
    import matplotlib.patheffects as pe  # heavy: matplotlib
    from matplotlib.patches import Polygon  # heavy: matplotlib

    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--video output {path}: expected a .gif or .mp4 file name")
    frames = episode.frames
    if not frames:
        raise ValueError(f"episode {episode.name}: no frames to draw (was it driven?)")
    fig = plt.figure(figsize=(4.5, 5.2), dpi=80)
    ax = fig.add_axes((0.02, 0.10, 0.96, 0.79))
    for _, paint, pts in episode.observer.lines:
        ax.plot(pts[:, 0], pts[:, 1], color=PAINT.get(paint, "k"), lw=0.8, zorder=1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    most = max(len(f["objects"]) for f in frames)
    patches = [ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=COLOURS["agent"], ec="k", lw=0.5, zorder=3))
               for _ in range(most)]
    ego_patch = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=COLOURS["ego"], ec="k", lw=0.8, zorder=4))
    trail, = ax.plot([], [], color=COLOURS["trail"], ls=":", lw=1.4, zorder=2)
    plan_line, = ax.plot([], [], "o-", color=COLOURS["plan"], ms=3, lw=1.6, zorder=6,
                         path_effects=[pe.Stroke(linewidth=3.2, foreground="white"), pe.Normal()])
    marks, = ax.plot([], [], "X", color=COLOURS["infraction"], ms=9, mec="white", mew=0.8, ls="none", zorder=7)
    title = ax.set_title("", fontsize=8)
    fig.legend(handles=legend_handles(), loc="lower center", ncol=3, fontsize=6.5, frameon=False)
    infractions = list(episode.infractions)
    ego_xy = np.array([f["ego"][:2] for f in frames])

    def draw(n):
        f = frames[n]
        x, y, yaw = f["ego"]
        for k, patch in enumerate(patches):
            if k < len(f["objects"]):
                ox, oy, oyaw, w, l = f["objects"][k]
                patch.set_xy(box_corners(np.array([ox, oy]), np.array(oyaw), w, l))
                patch.set_visible(True)
            else:
                patch.set_visible(False)
        ego_patch.set_xy(ego_corners(np.array([x, y]), np.array(yaw)))
        trail.set_data(ego_xy[: n + 1, 0], ego_xy[: n + 1, 1])
        plan = np.asarray(f["plan_global"]) if f["plan_global"] is not None else np.zeros((0, 2))
        plan_line.set_data(plan[:, 0] if len(plan) else [], plan[:, 1] if len(plan) else [])
        ax.set_xlim(x - VIEW_M, x + VIEW_M)
        ax.set_ylim(y - VIEW_M, y + VIEW_M)
        score = frame_score(f, infractions, f["t"], legacy=True)  # highway-env's DS has no off-lane share
        placed = np.array([i["xy"] for i in score["infractions"] if i.get("xy") is not None], float).reshape(-1, 2)
        marks.set_data(placed[:, 0], placed[:, 1])
        title.set_text(status_text(episode.name, f["t"], f["speed"], score))
        return patches + [ego_patch, trail, plan_line, marks, title]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    with atomic_path(path, suffix=path.suffix) as tmp:
        writer = PillowWriter(fps=fps) if path.suffix == ".gif" else FFMpegWriter(fps=fps)
        anim.save(str(tmp), writer=writer)
    plt.close(fig)
    return path
