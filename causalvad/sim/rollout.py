"""A closed-loop rollout driven from outside the package, scored as `causalvad drive` scores its own.

A planner that lives elsewhere drives the registered env (``gymnasium.make("causalvad/DrivingWorld-v0")``)
with its own loop and writes what it did to a rollout file (plain numpy, ``ROLLOUT.npz``):

  format        "causalvad-rollout/1"
  split         str: the split the routes were drawn from (the env's ``split``)
  route         (R,) int: the route indices driven (``env.reset(options={"route": i})``), in order
  plan          (S, 6, 2) float: every plan passed to ``env.step``, route after route, step after step
                (ego frame of that step's observation: x right, y forward, m, at 0.5 ... 3.0 s)
  plan_route    (S,) int: the position in ``route`` of each plan
  pdms_plan     (F, 6, 2) float: the plans for each route's PDMS key frames
                (``env.unwrapped.pdms_observations(pdms_every_s)``); F = 0 with ``pdms_every_s`` 0
  pdms_route    (F,) int: the position in ``route`` of each; pdms_step (F,) int: the frame's sim step
  reactive, replan_hz, duration_s (NaN: drawn per route), pdms_every_s, profile, pdms_profile:
                the env's settings (optional; the env's defaults: False, 2, NaN, 2, bench2drive, navsim-v1)

``score_rollout`` replays it: each route is drawn again, every recorded plan is stepped through a
fresh env (the env is deterministic, so the ego drives exactly as it did), and the route must end
exactly at its last plan; the infractions, DS and RC come from that replay, never from the file,
and the PDMS frames are scored with ``pdms_frames.score_frame``. The result is a DRIVE.json
(``drive.drive_result``, the writer `causalvad drive` uses), so `drive-compare` pairs it with
any other planner's run on the same routes and settings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causalvad.hashing import sha256_of_file
from causalvad.sim.drive import drive_result
from causalvad.sim.env import DrivingEnv
from causalvad.sim.pdms_frames import frame_steps, score_frame
from causalvad.sim.profile import driving_rules, pdms_rules
from causalvad.sim.routes import draw_route
from causalvad.sim.vector import route_record

FORMAT = "causalvad-rollout/1"
REQUIRED = ("format", "split", "route", "plan", "plan_route")
DEFAULTS = {"reactive": False, "replan_hz": 2.0, "duration_s": float("nan"), "pdms_every_s": 2.0,
            "profile": "bench2drive", "pdms_profile": "navsim-v1"}


def _plans(x, name: str, where: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (6, 2):
        raise ValueError(f"rollout {where}: array {name!r} has shape {x.shape}; expected (N, 6, 2) plans in metres")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"rollout {where}: array {name!r} holds NaN or inf")
    return x


def load_rollout(path) -> dict:
    """Read and check a rollout file (the module doc); errors name the file and the array."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rollout {path}: no such file; expected the .npz an outside planner's loop writes")
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except Exception as e:  # zip, header or dtype errors all mean the same to the user
        raise ValueError(f"rollout {path} cannot be read as .npz: {e}") from None
    for key in REQUIRED:
        if key not in raw:
            raise ValueError(f"rollout {path} lacks array {key!r}; expected {', '.join(REQUIRED)} (docs/external_planners.md)")
    if str(raw["format"]) != FORMAT:
        raise ValueError(f"rollout {path}: array 'format' is {str(raw['format'])!r}; expected {FORMAT!r}")
    out = {k: raw[k].item() if k in raw else v for k, v in DEFAULTS.items()}
    out.update(path=path, split=str(raw["split"]), route=np.asarray(raw["route"], dtype=np.int64).reshape(-1),
               plan=_plans(raw["plan"], "plan", str(path)), plan_route=np.asarray(raw["plan_route"], dtype=np.int64))
    out["pdms_plan"] = _plans(raw.get("pdms_plan", np.zeros((0, 6, 2))), "pdms_plan", str(path))
    out["pdms_route"] = np.asarray(raw.get("pdms_route", np.zeros(0)), dtype=np.int64)
    out["pdms_step"] = np.asarray(raw.get("pdms_step", np.zeros(0)), dtype=np.int64)
    if len(out["plan_route"]) != len(out["plan"]) or not len(out["pdms_route"]) == len(out["pdms_step"]) == len(out["pdms_plan"]):
        raise ValueError(f"rollout {path}: 'plan_route' must have one entry per plan, and 'pdms_route' / 'pdms_step' "
                         f"one per pdms_plan ({len(out['plan_route'])} for {len(out['plan'])}; "
                         f"{len(out['pdms_route'])} / {len(out['pdms_step'])} for {len(out['pdms_plan'])})")
    if not len(out["route"]):
        raise ValueError(f"rollout {path}: array 'route' is empty; expected the route indices driven")
    return out


def _replay(env, route, plans: np.ndarray, where: str) -> dict:
    """Step ``plans`` through ``env`` on ``route`` -> the last step's info; the episode must end at the last plan."""
    env.reset(options={"route_object": route})
    for j, plan in enumerate(plans):
        _, _, terminated, truncated, info = env.step(plan)
        if terminated or truncated:
            if j + 1 != len(plans):
                raise ValueError(f"{where}: the episode ended ({info['end']}) after {j + 1} plans, but the file holds "
                                 f"{len(plans)} for it (a plan after the end, or a different world or settings)")
            return info
    raise ValueError(f"{where}: the file's {len(plans)} plans end before the episode does; drive each route until "
                     "terminated or truncated")


def _pdms_frames(rollout: dict, position: int, route, road, prules, where: str) -> list[dict]:
    every = float(rollout["pdms_every_s"])
    if every <= 0:
        return []
    mine = rollout["pdms_route"] == position
    given = dict(zip(rollout["pdms_step"][mine].tolist(), rollout["pdms_plan"][mine]))
    want = frame_steps(route, every)
    if sorted(given) != want:
        raise ValueError(f"{where}: 'pdms_step' holds steps {sorted(given)}, the route's PDMS key frames every {every} s are "
                         f"{want} (env.unwrapped.pdms_observations({every}))")
    return [score_frame(route, k, given[k], road, prules) for k in want]


def score_rollout(world, rollout: dict, name: str = "external") -> dict:
    """DRIVE.json of ``rollout`` (``load_rollout``) replayed in ``world`` (a ``WorldConfig``)."""
    rules, prules = driving_rules(str(rollout["profile"])), pdms_rules(str(rollout["pdms_profile"]))
    duration = float(rollout["duration_s"])
    duration = None if not np.isfinite(duration) else duration
    env = DrivingEnv(world, rollout["split"], reactive=bool(rollout["reactive"]), replan_hz=float(rollout["replan_hz"]),
                     duration_s=duration, rules=rules)
    done = []
    for position, index in enumerate(rollout["route"].tolist()):
        where = f"rollout {rollout['path']}: route {index} (position {position})"
        route = draw_route(world, rollout["split"], int(index), duration, rules=rules)
        info = _replay(env, route, rollout["plan"][rollout["plan_route"] == position], where)
        done.append((route_record(env, route, info), _pdms_frames(rollout, position, route, env.road, prules, where)))
    record = {"rollout": str(rollout["path"]), "sha256": sha256_of_file(rollout["path"])}
    return drive_result(name, record, rollout["split"], bool(rollout["reactive"]), None, float(rollout["replan_hz"]),
                        world.seed, float(rollout["pdms_every_s"]), None, rules, prules, done)
