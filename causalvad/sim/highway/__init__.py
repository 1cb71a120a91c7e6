"""Zero-shot closed loop in highway-env (an external simulator: its roads, traffic and rules).

  scenarios.py  the four environments we drive (config, route and goal, time limit, abilities)
  frames.py     highway-env's frame -> our global frame -> the ego frame; map lines from lanes
  vehicle.py    the ego inside highway-env: our bicycle under our controller, or its IDM/MOBIL
  observe.py    highway-env state -> DrivingSample (raster as the world renders it, CAN bus, ...)
  episode.py    one episode: replanning at 2 Hz, 10 Hz steps, the infraction monitor
  drive.py      `causalvad drive --sim highway:ENV` -> DRIVE.json (the world's schema)
  table.py      highway_table(): the zero-shot table the lead's reproduce integrates
  video.py      GIF of an episode

highway-env is an optional extra (``pip install causalvad[highway]``); importing this package
works without it, and the first use raises an ImportError that says how to install it.
"""

from __future__ import annotations

HIGHWAY_ENV_VERSION = "1.12.1"


def import_highway_env():
    """The ``highway_env`` module, or an ImportError naming the extra to install."""
    try:
        import highway_env  # noqa: F401  (registers the gymnasium ids)
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(f"--sim highway:... needs highway-env=={HIGHWAY_ENV_VERSION}: "
                          f"pip install -e '.[highway]' (or pip install highway-env=={HIGHWAY_ENV_VERSION}); {e}") from None
    return highway_env
