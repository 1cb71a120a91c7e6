"""Batched closed-loop rollouts: several routes in flight, one planner call per re-planning step.

``drive_many`` keeps up to ``batch`` routes in flight, each in its own single-route
``DrivingEnv``. At every re-planning step (2 Hz by default) it gathers one ``planners.Query`` per
live route, plus the PDMS key frames of the routes that just started (``pdms_frames``: rendered
from the log, independent of the closed loop), calls ``planner.plan_batch`` once on all of them,
steps each env with its plan and scores the PDMS frames; a finished route frees its env for the
next one. Records come back in route order.

Why a plain loop and not ``gymnasium.vector.SyncVectorEnv``: the planners read the full
``DrivingSample`` (``env.sample``), not the Dict observation a vector env stacks; routes end at
different times and each starts from a given ``Route`` (autoreset would draw a new one); and
the privileged expert reads each env's state. The loop is the same gymnasium calls
(``reset(options={"route_object": ...})``, ``step(plan)``) a vector env would make.

Determinism: a route's record depends only on the route and on the planner's answers to its
queries. With ``planner_batch`` fixed (``planners.fixed_chunks``), those answers do not depend on
which other queries share a forward, so the records are the same for every ``batch`` (routes in
flight), including 1 (routes one after the other). ``planner_batch=1`` evaluates every query
alone (the serial path: the same bytes as ``drive.drive_route`` + ``pdms_frames.score_route_frames``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from causalvad.sim.driving_score import route_score
from causalvad.sim.pdms_frames import expert_context, frame_observations, score_frame
from causalvad.sim.planners import PLANNER_BATCH, Query
from causalvad.sim.roadmap import RoadGeometry


@dataclass
class _Run:
    """A route in flight."""

    position: int  # index into the caller's list of routes
    route: object
    env: object
    state: object = None
    frames: list = field(default_factory=list)  # [(sim step, sample)] still to plan
    scored: dict = field(default_factory=dict)  # sim step -> PDMS record
    info: dict = field(default_factory=dict)
    done: bool = False


def route_record(env, route, info: dict) -> dict:
    """The DRIVE.json record of the route ``env`` has just driven (``drive.drive_route``'s)."""
    mon = env.monitor
    legacy = route.rules.off_road == "box_corner"  # legacy records keep their old fields only
    score = route_score(mon.route_completion, mon.infractions, 0.0 if legacy else mon.outside_share)
    lat = route.sim.scene.latents
    extra = {} if legacy else {"outside_share": mon.outside_share}
    return {"name": route.name, "index": route.index, "road_type": lat.road_type, "maneuver": lat.maneuver,
            "abilities": list(route.abilities), "duration_s": route.duration_s, "length_m": route.length_m,
            "end": info["end"], "end_time_s": info["time_s"], **score, **extra, "infractions": mon.infractions,
            "contacts": mon.contacts}


def drive_many(world, split: str, planner, routes: list, reactive: bool = False, replan_hz: float = 2.0,
               duration_s=None, pdms_every_s: float = 2.0, batch: int = 8, planner_batch: int = PLANNER_BATCH,
               on_done=None, progress=None, pdms_rules=None) -> list[tuple[dict, list]]:
    """Drive ``routes`` (``Route`` objects, or callables ``() -> Route`` drawn when a slot frees)
    closed loop -> [(record, PDMS frame records)] in their order. Each route is driven and
    scored under its own ``rules``; the PDMS frames under ``pdms_rules`` (``profile.PdmsRules``
    or a preset name; default ``navsim-v1``).

    ``on_done(position, env, record)`` runs when a route ends, before its env is reused (videos,
    the inertia test's speed trace); ``progress``: a tqdm-like object, ``update(1)`` per route.
    """
    from causalvad.sim.env import DrivingEnv  # heavy: gymnasium

    if batch < 1:
        raise ValueError(f"batch {batch}: expected the number of routes in flight, >= 1")
    if planner_batch < 1:
        raise ValueError(f"planner_batch {planner_batch}: expected >= 1")
    queue = deque(enumerate(routes))
    free = [DrivingEnv(world, split, reactive=reactive, replan_hz=replan_hz, duration_s=duration_s)
            for _ in range(min(batch, len(routes)))]
    live: list[_Run] = []
    results: dict[int, tuple[dict, list]] = {}
    while queue or live:
        while queue and free:
            position, route = queue.popleft()
            route = route() if callable(route) else route
            env = free.pop()
            env.reset(options={"route_object": route})
            frames = frame_observations(route, world, pdms_every_s) if pdms_every_s > 0 else []
            live.append(_Run(position, route, env, frames=frames))
        queries, owners = [], []
        for run in live:
            e = run.env
            queries.append(Query(e.sample, run.state, (e.route, e.ego, e.tracks, e.step_index)))
            owners.append((run, None))
        for run in live:
            for k, sample in run.frames:
                queries.append(Query(sample, None, expert_context(run.route, k)))
                owners.append((run, k))
            run.frames = []
        plans, states = planner.plan_batch(queries, planner_batch)
        for (run, k), plan, state in zip(owners, plans, states):
            if k is not None:
                run.scored[k] = score_frame(run.route, k, plan, run.env.road, pdms_rules)
                continue
            run.state = state
            _, _, terminated, truncated, run.info = run.env.step(plan)
            run.done = bool(terminated or truncated)
        for run in [r for r in live if r.done]:
            record = route_record(run.env, run.route, run.info)
            if on_done is not None:
                on_done(run.position, run.env, record)
            results[run.position] = (record, [run.scored[k] for k in sorted(run.scored)])
            live.remove(run)
            free.append(run.env)
            if progress is not None:
                progress.update(1)
    return [results[i] for i in range(len(routes))]


def pdms_many(world, split: str, planner, routes: list, perturbs: dict, every_s: float = 2.0, batch: int = 8,
              planner_batch: int = PLANNER_BATCH, progress=None, pdms_rules=None) -> dict[str, list[dict]]:
    """NAVSIM's PDMS alone (no closed loop) on the key frames of ``routes`` under each
    ``perturbs`` entry ({label: perturb dict or None}, set as ``planner.perturb``) ->
    {label: [frame record, in route then frame order]}. Each frame is rendered once; ``batch``
    routes share the planner calls (which, as in ``drive_many``, does not change the result)."""
    out: dict[str, list[dict]] = {label: [] for label in perturbs}
    before = getattr(planner, "perturb", None)
    for start in range(0, len(routes), batch):
        group = [r() if callable(r) else r for r in routes[start:start + batch]]
        roads = [RoadGeometry(route.sim.scene.road) for route in group]
        frames = [(g, k, sample) for g, route in enumerate(group) for k, sample in frame_observations(route, world, every_s)]
        queries = [Query(sample, None, expert_context(group[g], k)) for g, k, sample in frames]
        for label, perturb in perturbs.items():
            if hasattr(planner, "perturb"):
                planner.perturb = perturb
            elif perturb:
                raise ValueError(f"perturbation {label!r}: {type(planner).__name__} reads no ego status")
            plans, _ = planner.plan_batch(queries, planner_batch)
            out[label] += [score_frame(group[g], k, plan, roads[g], pdms_rules) for (g, k, _), plan in zip(frames, plans)]
        if progress is not None:
            progress.update(len(group))
    if hasattr(planner, "perturb"):
        planner.perturb = before
    return out
