"""The navigation command of a world frame: from the expert's own future (VAD) or from the route.

``WorldConfig.command_source`` picks it:

* ``"future"`` (default): VAD's rule (``geometry.command_from_future``) on the sample's own expert
  future: right when the position 3 s ahead is >= 2 m to the right, left when >= 2 m to the
  left, else straight. Because it reads the future, it carries part of the expert's response:
  an expert that brakes in a bend travels less far and may get "straight" where one that keeps
  its speed gets "left"; the two arms of a do()-pair can then differ in their input.
* ``"route"``: the same +-2 m rule on the *route* (what a navigation system knows), at the point
  the ego would reach at its current speed in ``route_command_horizon_s`` seconds (default 3 s,
  VAD's future): the route's centre line at arclength s_ego + v0 * horizon, in the key frame's
  ego frame. It reads only the present (position, speed) and the route, so the two arms of a
  pair, which share their past, always get the same command.
"""

from __future__ import annotations

import numpy as np

from causalvad.geometry import command_from_future
from causalvad.world.config import COMMAND_SOURCES
from causalvad.world.paths import Path


def route_command(route: Path, ego_xy: np.ndarray, ego_yaw: float, speed: float, horizon_s: float) -> int:
    """0 right, 1 left, 2 straight: the +-2 m rule on the route point ``speed * horizon_s`` metres
    (m/s times s) ahead of the ego's projection on ``route``; ``ego_xy`` (2,) global m, ``ego_yaw`` rad."""
    from causalvad.world.frames import EgoFrame  # heavy: shapely

    s_ego = float(route.project(np.asarray(ego_xy, dtype=np.float64))[0])
    target, _ = route.pose(s_ego + max(float(speed), 0.0) * float(horizon_s))
    return command_from_future(EgoFrame(ego_xy, ego_yaw).points(np.asarray(target)[None]))


def frame_command(source: str, ego_future: np.ndarray, route: Path, ego_xy: np.ndarray, ego_yaw: float, speed: float,
                  horizon_s: float) -> int:
    """The command of one key frame by ``source`` (see the module docstring); ``ego_future`` (6, 2) m."""
    if source == "future":
        return command_from_future(ego_future)
    if source == "route":
        return route_command(route, ego_xy, ego_yaw, speed, horizon_s)
    raise ValueError(f"world config field 'command_source' is {source!r}; expected one of {', '.join(COMMAND_SOURCES)}")
