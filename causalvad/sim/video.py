"""Rollout videos: the route in bird's-eye view, one frame per re-planning (2 Hz by default):
map lines, agents' boxes, the ego box and its trail, and the plan being tracked; written through
matplotlib's animation writers (GIF with PillowWriter; ``.mp4`` with FFMpegWriter when ffmpeg
is installed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.atomic import atomic_path
from causalvad.geometry import box_corners
from causalvad.sim.collisions import ego_corners

VIEW_M = 35.0  # half width of the view around the ego (m)
PAINT = {"yellow": "#d4a017", "white": "#999999", "crossing": "#6699cc", "curb": "#333333"}


def write_route_video(env, path, fps: int = 4) -> Path:
    """The route ``env`` has just driven -> ``path`` (.gif or .mp4), written atomically."""
    import matplotlib  # heavy: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: matplotlib
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter  # heavy: matplotlib
    from matplotlib.patches import Polygon  # heavy: matplotlib

    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--video output {path}: expected a .gif or .mp4 file name")
    route, hist, tracks = env.route, env.history, env.tracks
    start = route.start_step
    xy = np.asarray(hist["xy"])
    yaw = np.asarray(hist["yaw"])
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=80)
    for el in route.sim.scene.road.elements:
        ax.plot(el.points[:, 0], el.points[:, 1], color=PAINT.get(el.paint, "k"), lw=0.8, zorder=1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    agent_patches = [ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc="#4477aa", ec="k", lw=0.5, zorder=3))
                     for _ in range(len(tracks.labels))]
    ego_patch = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc="#cc3311", ec="k", lw=0.8, zorder=4))
    trail, = ax.plot([], [], color="#cc3311", lw=1.0, zorder=2)
    plan_line, = ax.plot([], [], "o-", color="#009988", ms=2.5, lw=1.2, zorder=5)
    title = ax.set_title("", fontsize=8)
    frames = env.plans

    def draw(n):
        entry = frames[n]
        step = entry["step"]
        i = min(step - start, len(xy) - 1)
        for a, patch in enumerate(agent_patches):
            k = min(step, tracks.xy.shape[1] - 1)
            patch.set_xy(box_corners(tracks.xy[a, k], tracks.yaw[a, k], tracks.size[a, 0], tracks.size[a, 1]))
        ego_patch.set_xy(ego_corners(xy[i], yaw[i]))
        trail.set_data(xy[: i + 1, 0], xy[: i + 1, 1])
        plan = np.asarray(entry["plan_global"])
        plan_line.set_data(plan[:, 0], plan[:, 1])
        ax.set_xlim(xy[i, 0] - VIEW_M, xy[i, 0] + VIEW_M)
        ax.set_ylim(xy[i, 1] - VIEW_M, xy[i, 1] + VIEW_M)
        title.set_text(f"{route.name}  t={step * route.dt:.1f} s  v={hist['speed'][i]:.1f} m/s")
        return agent_patches + [ego_patch, trail, plan_line, title]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    writer = PillowWriter(fps=fps) if path.suffix == ".gif" else FFMpegWriter(fps=fps)
    with atomic_path(path, suffix=path.suffix) as tmp:
        anim.save(str(tmp), writer=writer)
    plt.close(fig)
    return path
