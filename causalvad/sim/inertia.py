"""The inertia test: does a planner that reads its own speed ever start?

Each route: a straight road, the ego standing (0 m/s) at the expert's standstill gap (2.5 m,
``world.expert.IDM_S0``) behind a standing lead car that drives off ``t_go`` s after the hand-over
(0.5..2 s, drawn) and speeds up to a cruise of 8..13.5 m/s (1.5 m/s^2); nothing else on the road.
The expert's log starts behind it. Measured: the time from the lead's start to the ego's first
speed above ``START_SPEED`` (None when it never starts before the route ends), and the share of
routes where that time is at most ``START_WITHIN_S`` (3 s).

The control that could refute a start: a *false start* is the ego above ``START_SPEED`` before the
lead moves (between the hand-over and ``t_go``), driving at a car that stands. A planner that
ignores the lead "starts" at once on every route; so a false start does not count as a start, its
share is reported beside the start rate, and the mean time to start is over the true starts.

Route i draws from ``SeedSequence([world seed, INERTIA_STREAM, i])``; weather and everything
the sensors need come from the split's latents of that draw.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from causalvad.sim.drive import round_floats
from causalvad.sim.routes import make_route
from causalvad.world.agents import CLASS, SIZES, AgentSpec, speed_schedule
from causalvad.world.expert import EGO_FRONT, IDM_S0
from causalvad.world.latents import draw_latents
from causalvad.world.roads import straight_road
from causalvad.world.scenario import Scene
from causalvad.world.simulate import run_scene

INERTIA_STREAM = 11
START_SPEED = 0.5  # m/s
START_WITHIN_S = 3.0
DURATION_S = 12.0
HANDOVER_S = 2.0


def inertia_route(cfg, index: int):
    """(Route, lead start time in s of scene time)."""
    seq = np.random.SeedSequence([cfg.seed, INERTIA_STREAM, int(index)])
    rng = np.random.default_rng(seq)
    dt = 1.0 / cfg.sim_hz
    total = HANDOVER_S + DURATION_S + 5.0 + 3.0 + 1.0
    steps = int(round(total / dt)) + 1
    latents = draw_latents(rng, cfg, "val", int(round(2 * (total - 5.0))) + 1)
    latents = dataclasses.replace(latents, road_type="straight", maneuver="straight", arms=(), midblock_crosswalk=False,
                                  pedestrians=False, ped_at_crosswalk=False, jaywalk=False, lead_braking=False,
                                  event_at_junction=False, crossing_traffic=False, cut_in=False, barriers=False, cones=False,
                                  construction_vehicle=False, equilibrium_start=True)
    road = straight_road()
    route = road.routes["straight"]
    s0 = 100.0
    t_go = HANDOVER_S + float(rng.uniform(0.5, 2.0))
    cruise = float(rng.uniform(8.0, 13.5))
    size = SIZES["car"]
    lead = AgentSpec(CLASS["car"], size, "lead", path=route, group="ego", s0=s0 + EGO_FRONT + IDM_S0 + size[1] / 2, v0=0.0,
                     v_des=speed_schedule(steps, dt, 0.0, [(t_go, cruise)]), a_max=1.5, idm=False,
                     reflectivity=float(rng.uniform(0.3, 0.9)), tags={"inertia": True})
    scene = Scene(latents, road, route, s0, 0.0, cruise, steps, dt, specs=[lead], followers=[])
    sim = run_scene(scene, cfg.collision_margin)
    made = make_route(sim, f"inertia-{int(index):04d}", "val", int(index), DURATION_S,
                      [cfg.seed, INERTIA_STREAM, int(index)], time_slack_s=5.0, min_duration_s=1.0)
    if made is None:
        raise RuntimeError(f"inertia route {index}: the scene does not fit the map")
    return made, t_go


def false_start(times: np.ndarray, speeds: np.ndarray, t_go: float) -> bool:
    """Whether the ego ran above START_SPEED before ``t_go`` (s), while the lead still stood."""
    before = np.asarray(times) < t_go - 1e-9
    return bool(np.any(np.asarray(speeds)[before] > START_SPEED))


def time_to_start(times: np.ndarray, speeds: np.ndarray, t_go: float) -> float | None:
    """Seconds from ``t_go`` to the first speed above START_SPEED at or after it (None: never)."""
    moving = np.flatnonzero((np.asarray(times) >= t_go - 1e-9) & (np.asarray(speeds) > START_SPEED))
    return None if len(moving) == 0 else float(times[moving[0]] - t_go)


def run_inertia(world, planner_spec, data_dir=None, routes: int = 10, perturb=None, reactive: bool = False,
                seed: int = 0, batch: int = 8, planner_batch: int | None = None) -> dict:
    """The inertia test on ``routes`` routes (``planner_spec``: a spec or a planner object, as
    ``drive.run_drive``; ``batch`` routes in flight, which does not change the result)."""
    from causalvad.sim.planners import PLANNER_BATCH, make_planner  # heavy: torch
    from causalvad.sim.vector import drive_many  # heavy: torch

    if isinstance(planner_spec, str):
        planner, _ = make_planner(planner_spec, data_dir, None, perturb=perturb, seed=seed)
    else:
        planner = planner_spec
    drawn = [inertia_route(world, i) for i in range(routes)]
    starts: dict[int, float | None] = {}
    early: dict[int, bool] = {}

    def on_done(position, env, rec):
        times, speeds, t_go = np.asarray(env.history["t"]), np.asarray(env.history["speed"]), drawn[position][1]
        starts[position], early[position] = time_to_start(times, speeds, t_go), false_start(times, speeds, t_go)

    done = drive_many(world, "val", planner, [route for route, _ in drawn], reactive=reactive, pdms_every_s=0.0, batch=batch,
                      planner_batch=PLANNER_BATCH if planner_batch is None else int(planner_batch), on_done=on_done)
    records = []
    for position, ((route, t_go), (rec, _)) in enumerate(zip(drawn, done)):
        start = starts[position]
        records.append({"name": route.name, "lead_start_s": round(t_go, 3), "time_to_start_s": start,
                        "false_start": early[position],
                        "started_within_3s": bool(not early[position] and start is not None and start <= START_WITHIN_S),
                        "rc": rec["rc"], "infractions": rec["infractions"]})
    started = [r["time_to_start_s"] for r in records if r["time_to_start_s"] is not None and not r["false_start"]]
    return round_floats({"num_routes": routes, "start_rate": float(np.mean([r["started_within_3s"] for r in records])),
                         "false_start_rate": float(np.mean([r["false_start"] for r in records])),
                         "mean_time_to_start_s": float(np.mean(started)) if started else None, "routes": records})
