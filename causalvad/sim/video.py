"""Rollout videos: the route in bird's-eye view, one frame per re-planning (2 Hz by default),
written through matplotlib's animation writers (GIF with PillowWriter; ``.mp4`` with
FFMpegWriter when ffmpeg is installed).

Each frame draws, with a legend below the map:
  map lines (paint colours), agents' boxes (blue), the ego box (red) and its trail (dark grey,
  dotted), the plan being tracked (teal, outlined in white, drawn above the ego so it is never
  hidden under it), each infraction so far (a magenta cross where it happened), and a status
  line: time, speed, the running driving score, route completion and the infractions so far.

The running score is ``driving_score.route_score`` of the route completion when that frame's plan
is made and the infractions up to then (``frame_score``): the DS the route would get were it to
end there (DRIVE.json's DS is the same rule at the route's end).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.atomic import atomic_path
from causalvad.geometry import box_corners
from causalvad.sim.collisions import ego_corners
from causalvad.sim.driving_score import route_score

VIEW_M = 35.0  # half width of the view around the ego (m)
PAINT = {"yellow": "#d4a017", "white": "#999999", "crossing": "#6699cc", "curb": "#333333"}
COLOURS = {"ego": "#cc3311", "trail": "#444444", "plan": "#009988", "agent": "#4477aa", "infraction": "#aa3377"}


def frame_score(entry: dict, infractions: list[dict], time_s: float, legacy: bool = False) -> dict:
    """The running score at one frame: {'ds' 0..100, 'rc' 0..1, 'infractions': those with
    ``time_s`` <= the frame's}. ``entry``: an ``env.plans`` item (its 'route_completion' and
    'outside_share' at the frame); ``legacy``: the off-lane share is not penalised (as DRIVE.json)."""
    so_far = [inf for inf in infractions if inf.get("time_s", 0.0) <= time_s + 1e-9]
    share = 0.0 if legacy else float(entry.get("outside_share", 0.0))
    score = route_score(float(entry.get("route_completion", 0.0)), so_far, share)
    return {"ds": score["ds"], "rc": score["rc"], "infractions": so_far}


def status_text(route_name: str, time_s: float, speed: float, score: dict) -> str:
    """The frame's title: route, time, speed; then DS so far, RC (%) and the latest infraction."""
    kinds = [inf["kind"] for inf in score["infractions"]]
    last = f", last {kinds[-1].replace('_', ' ')}" if kinds else ""
    return (f"{route_name}  t={time_s:.1f} s  v={speed:.1f} m/s\n"
            f"DS so far {score['ds']:.1f}  RC {100 * score['rc']:.0f} %  infractions {len(kinds)}{last}")


def legend_handles() -> list:
    """What the legend names: ego, trail, plan, agents, infraction."""
    from matplotlib.lines import Line2D  # heavy: matplotlib
    from matplotlib.patches import Patch  # heavy: matplotlib

    return [Patch(fc=COLOURS["ego"], ec="k", label="ego"),
            Line2D([], [], color=COLOURS["trail"], ls=":", lw=1.4, label="ego trail"),
            Line2D([], [], color=COLOURS["plan"], marker="o", ms=3, lw=1.6, label="plan (3 s)"),
            Patch(fc=COLOURS["agent"], ec="k", label="agents"),
            Line2D([], [], color=COLOURS["infraction"], marker="X", ms=7, ls="none", label="infraction")]


def route_frames(env, fig):
    """Draw ``env``'s route onto ``fig``: returns ``draw(n)`` (frame n, -> the artists) and the
    frame count. ``env``: a ``DrivingEnv`` that has just driven its route."""
    import matplotlib.patheffects as pe  # heavy: matplotlib
    from matplotlib.patches import Polygon  # heavy: matplotlib

    route, hist, tracks = env.route, env.history, env.tracks
    start = route.start_step
    xy = np.asarray(hist["xy"])
    yaw = np.asarray(hist["yaw"])
    legacy = route.rules.off_road == "box_corner"
    infractions = list(env.monitor.infractions)
    ax = fig.add_axes((0.02, 0.10, 0.96, 0.79))
    for el in route.sim.scene.road.elements:
        ax.plot(el.points[:, 0], el.points[:, 1], color=PAINT.get(el.paint, "k"), lw=0.8, zorder=1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    agent_patches = [ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=COLOURS["agent"], ec="k", lw=0.5, zorder=3))
                     for _ in range(len(tracks.labels))]
    trail, = ax.plot([], [], color=COLOURS["trail"], ls=":", lw=1.4, zorder=2)
    ego_patch = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc=COLOURS["ego"], ec="k", lw=0.8, zorder=4))
    plan_line, = ax.plot([], [], "o-", color=COLOURS["plan"], ms=3, lw=1.6, zorder=6,
                         path_effects=[pe.Stroke(linewidth=3.2, foreground="white"), pe.Normal()])
    marks, = ax.plot([], [], "X", color=COLOURS["infraction"], ms=9, mec="white", mew=0.8, ls="none", zorder=7)
    title = ax.set_title("", fontsize=8)
    fig.legend(handles=legend_handles(), loc="lower center", ncol=3, fontsize=6.5, frameon=False)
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
        score = frame_score(entry, infractions, step * route.dt, legacy)
        placed = np.array([inf["xy"] for inf in score["infractions"] if inf.get("xy") is not None], float).reshape(-1, 2)
        marks.set_data(placed[:, 0], placed[:, 1])
        ax.set_xlim(xy[i, 0] - VIEW_M, xy[i, 0] + VIEW_M)
        ax.set_ylim(xy[i, 1] - VIEW_M, xy[i, 1] + VIEW_M)
        title.set_text(status_text(route.name, step * route.dt, hist["speed"][i], score))
        return agent_patches + [ego_patch, trail, plan_line, marks, title]

    return draw, len(frames)


def write_route_video(env, path, fps: int = 4) -> Path:
    """The route ``env`` has just driven -> ``path`` (.gif or .mp4), written atomically."""
    import matplotlib  # heavy: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: matplotlib
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter  # heavy: matplotlib

    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--video output {path}: expected a .gif or .mp4 file name")
    fig = plt.figure(figsize=(4.5, 5.2), dpi=80)
    draw, count = route_frames(env, fig)
    anim = FuncAnimation(fig, draw, frames=count, blit=False)
    writer = PillowWriter(fps=fps) if path.suffix == ".gif" else FFMpegWriter(fps=fps)
    with atomic_path(path, suffix=path.suffix) as tmp:
        anim.save(str(tmp), writer=writer)
    plt.close(fig)
    return path
