"""Routes for the closed loop: scenes drawn from the world's SCM, long enough to drive.

A route is one scene of a split, drawn as ``world.generate`` draws stored scenes (latents, then
``build_scene``, then ``run_scene``: the logged agents and the expert's log) but from its own
seed stream, ``SeedSequence([world seed, split number, ROUTE_STREAM, route index, attempt])``,
so routes are new scenes of the split's distribution (never the stored ones) and route i of a
split is the same for every planner and every run.

Timeline (seconds of scene time): 0..2 the logged history (the ego is the expert's log);
at ``start_step`` (2 s) the planner takes over. The *goal* is where the expert's log stands
``duration_s`` later (20..40 s, drawn per route): route completion is progress towards it along
the route. The scene is laid out for ``time_slack_s`` past that (5 s), plus 3 s of agent
futures for the sensors' targets.

The metric profile (``sim.profile.DrivingRules``) sets how long the scene is simulated past
the goal time: ``log_slack_s`` (the ``legacy`` profile: ``TIME_SLACK_S``, 5 s, its time limit;
``bench2drive``: 65 s, so that a slower planner still arrives and the 60 s blocked rule can act).
The scene is always *laid out* for the legacy length (the same draws, the same agents where
they are) and only simulated longer, so route i is the same scene under every profile except
where the world's repair (an agent the expert would hit is removed) acts on the longer log.

The world's roads are finite (arms of 240 m): the scene builder places the ego further back the
longer the scene, so a drawn scene whose expert would start off the mapped road is redrawn with
the same draws and a duration ``DURATION_STEP_S`` shorter (not below 20 s, then the next
attempt), and a goal within 40 m of the road's end is pulled back to it. Long routes are hence
rarer at high cruise speeds on straight roads (reported per route as ``duration_s``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from causalvad.sim.profile import DrivingRules, driving_rules
from causalvad.world.config import SPLITS, WorldConfig, check_split
from causalvad.world.latents import draw_latents
from causalvad.world.scenario import build_scene
from causalvad.world.simulate import SceneFailed, SimulatedScene, run_scene

ROUTE_STREAM = 7  # third entropy word: keeps route seeds apart from the stored shards' scenes
DURATION_S = (20.0, 40.0)
TIME_SLACK_S = 5.0  # s past the goal time a scene is laid out for (the legacy profile's time limit)
HISTORY_S = 2.0
TAIL_S = 3.0  # s of logged agent futures past the time limit (the sensors' 3 s targets)
DURATION_STEP_S = 2.5  # a scene that does not fit the map is redrawn this much shorter
MAP_END_MARGIN = 40.0  # m kept between the goal and the end of the mapped road
ABILITIES = ("merging", "emergency_brake", "give_way", "turning", "construction")


@dataclass
class Route:
    """One closed-loop route. ``sim``: the log (scene, expert, agents; sim steps of scene.dt).
    start_step: first step the planner drives; goal_step: the expert's log reaches the goal
    there; limit_step: the env ends the route there at the latest (legacy: its time limit;
    bench2drive: where the log ends); start_s / goal_s: route arclengths (m) of the ego origin
    at start and at the goal; abilities: the Bench2Drive-style abilities it tests; rules: the
    ``DrivingRules`` it is driven and scored under."""

    name: str
    split: str
    index: int
    sim: SimulatedScene
    start_step: int
    goal_step: int
    limit_step: int
    start_s: float
    goal_s: float
    sensor_seed: list
    abilities: list = field(default_factory=list)
    rules: DrivingRules = field(default_factory=driving_rules)

    @property
    def dt(self) -> float:
        return self.sim.scene.dt

    @property
    def duration_s(self) -> float:
        return (self.goal_step - self.start_step) * self.dt

    @property
    def length_m(self) -> float:
        return self.goal_s - self.start_s

    @property
    def speed_limit(self) -> float:
        """m/s: the route's cruise speed, the free speed the world's road sets for its expert
        (what Bench2Drive's time limit reads as the road's speed limit)."""
        return float(self.sim.scene.cruise)


def abilities_of(sim: SimulatedScene) -> list[str]:
    """Which abilities the scene's agents call for (roles the scenario placed, not latents: an
    agent the repair removed does not count)."""
    roles = {sp.role for sp in sim.tracks.specs}
    braking = any(sp.role == "lead" and sp.tags.get("braking") for sp in sim.tracks.specs)
    out = {
        "merging": "cut_in" in roles,
        "emergency_brake": braking or "jaywalker" in roles,
        "give_way": "crossing" in roles,
        "turning": sim.scene.latents.maneuver != "straight",
        "construction": "zone" in roles,
    }
    return [k for k in ABILITIES if out[k]]


def make_route(sim: SimulatedScene, name: str, split: str, index: int, duration_s: float, sensor_seed: list,
               time_slack_s: float = TIME_SLACK_S, min_duration_s: float = DURATION_S[0],
               rules: DrivingRules | None = None) -> Route | None:
    """A route over a simulated scene, or None when the map cannot hold ``min_duration_s``.
    ``time_slack_s``: how far past the goal the log runs (beyond ``TAIL_S``); the route's
    ``limit_step`` is there, or where the log ends if sooner."""
    rules = driving_rules(rules)
    dt = sim.scene.dt
    route = sim.scene.route
    start = int(round(HISTORY_S / dt))
    s_log, _ = route.project(sim.ego.xy)
    if s_log[0] < 0.0:
        return None
    last_ok = np.flatnonzero(s_log <= route.length - MAP_END_MARGIN)
    steps_needed_tail = int(round((time_slack_s + TAIL_S) / dt))  # the log must outlast the limit
    goal = start + int(round(duration_s / dt))
    goal = min(goal, int(last_ok.max()) if len(last_ok) else start, len(s_log) - 1 - steps_needed_tail)
    if (goal - start) * dt < min_duration_s - 1e-9:
        return None
    limit = min(goal + int(round(time_slack_s / dt)), len(s_log) - 1 - int(round(TAIL_S / dt)))
    return Route(name, split, index, sim, start, goal, limit, float(s_log[start]), float(s_log[goal]), list(sensor_seed),
                 abilities_of(sim), rules)


def draw_route(cfg: WorldConfig, split: str, index: int, duration_s: tuple | float | None = None,
               time_slack_s: float = TIME_SLACK_S, rules: DrivingRules | str | None = None) -> Route:
    """Route ``index`` of ``split`` (see the module doc). ``duration_s``: a (lo, hi) range the
    duration is drawn from (default 20..40 s) or a fixed value; ``time_slack_s``: the slack
    the scene is laid out for; ``rules``: the driving profile (default ``bench2drive``), whose
    ``log_slack_s`` (when longer) extends the simulation."""
    check_split(split)
    if not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"route index {index!r}: expected an integer >= 0")
    lo, hi = (duration_s, duration_s) if isinstance(duration_s, (int, float)) else (duration_s or DURATION_S)
    if not 0 < lo <= hi:
        raise ValueError(f"route duration range {lo}..{hi} s: expected 0 < lo <= hi")
    rules = driving_rules(rules)
    log_slack_s = max(time_slack_s, rules.log_slack_s)
    split_id = SPLITS.index(split)
    for attempt in range(4 * cfg.max_scene_attempts):
        seq = np.random.SeedSequence([cfg.seed, split_id, ROUTE_STREAM, int(index), attempt])
        draw_seq, _, duration_seq = seq.spawn(3)
        duration = float(np.round(np.random.default_rng(duration_seq).uniform(lo, hi) * 2) / 2)
        while True:
            num_frames = int(round(2 * (duration + time_slack_s + TAIL_S - 3.0))) + 1
            rng = np.random.default_rng(draw_seq)  # the same draws at every duration
            latents = draw_latents(rng, cfg, split, num_frames)
            scene = build_scene(rng, cfg, latents)
            fits = float(scene.s0) >= 0.0
            if fits or duration - DURATION_STEP_S < min(lo, DURATION_S[0]) - 1e-9:
                break
            duration -= DURATION_STEP_S
        if not fits:
            continue
        extra = int(round((log_slack_s - time_slack_s) / scene.dt))
        if extra:
            scene = _longer(scene, extra)
        try:
            sim = run_scene(scene, cfg.collision_margin)
        except SceneFailed:
            continue
        name = f"route-{split}-{int(index):04d}"
        made = make_route(sim, name, split, int(index), duration, [cfg.seed, split_id, ROUTE_STREAM, int(index), attempt],
                          time_slack_s=log_slack_s, min_duration_s=min(lo, DURATION_S[0]), rules=rules)
        if made is not None:
            return made
    raise RuntimeError(f"split {split!r} route {index}: no drivable scene in {4 * cfg.max_scene_attempts} attempts")


def _longer(scene, extra: int):
    """``scene`` simulated ``extra`` steps longer: every agent's per-step schedule (desired speed,
    lateral profile) holds its last value."""

    def hold(sp):
        pad = {}
        for name in ("v_des", "d_profile"):
            value = getattr(sp, name)
            if value is not None:
                pad[name] = np.concatenate([value, np.full(extra, value[-1])])
        return dataclasses.replace(sp, **pad) if pad else sp

    return dataclasses.replace(scene, steps=scene.steps + extra, specs=[hold(sp) for sp in scene.specs],
                               followers=[hold(sp) for sp in scene.followers])
