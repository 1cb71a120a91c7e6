"""The exposure-preserving oracle: each cause acts on the expert as often as in the default world,
and no map correlate travels with it (``WorldConfig.decorrelated=true``, ``oracle_mode="exposure"``).

Why a second oracle: the first (``causalvad.world.oracle``, ``oracle_mode="marginals"``) keeps
the latent marginals but not *exposure*, the frames where a cause acts on the expert. On the nano
world (seed 0, train) its jaywalker frames fell 42 -> 11, pedestrians crossing the route
1,318 -> 617 (those who lost their crosswalk walked the sidewalk) and braking-lead frames rose
45 -> 191 (leads braked at random times instead of before a junction, mostly in the 2 s of
history). A control that sees less of a cause than the planner it judges cannot show that the
cause is learnable.

How: two default draws from the same rng, ``draw_latents`` under the configured knobs.

* A, the *causes*: the scene's first draw, the very latents the default world draws for this
  scene (same seed, same shard, same scene number: common random numbers; ``exposure_scene``
  below carries them on to the layout of A's cause agents). From A: pedestrians, jaywalker,
  lead braking, cut-in, cones, and the scene's dynamics (density, weather, cruise, equilibrium
  start, so ego inertia is as in the default world).
* B, the *map*: road type, manoeuvre, arms, mid-block crosswalk; barriers and their
  construction vehicle (a correlate of cones, placed apart: ``coupled=False``); and crossing
  traffic, which needs B's junction (physics, not confounding: drawn with the road at the
  default world's rate given a junction, so its rate is kept, though not scene by scene).

A's causes keep their timing without their correlate, through virtual anchors: where A's road
had its junction centre and its crosswalks, in metres along its route from the ego's start,
laid out as ``build_scene`` lays out A's road (``Latents.anchor_junction_m``,
``anchor_crosswalks_m``; the crosswalks' reach drawn for the scene's own manoeuvre, see
``_crosswalk_anchors``). A lead that A timed to its junction brakes as before that junction
(``brake_at_anchor``), and pedestrians A sent across its crosswalks cross B's route at those
distances (``cross_at_anchor``, ``scenario._cross_at_anchor``): no junction and no paint travel
with them.

The scene (``exposure_scene``, what ``generate`` lays out): A + B's latents on B's map, with
their cause agents replaced by the *default scene's own*. A copy of the rng from before the draws
re-draws A and lays out the default world's very scene; its lead (braking or not), cut-in,
jaywalker and the pedestrians crossing its route are moved onto B's route at the same arclength
from the ego's start and the same lateral offset, with their own speed schedules, and the ego
starts at that scene's speed. Why: A's latents alone left the layout (when a jaywalker steps out
and how far ahead, when a cut-in comes) to a fresh draw on B's road, so a cause met in 7 scenes
(the jaywalker on nano train) kept its rate but not its frames. The anchors above stay what the
latents say (the pairs of ``world.pairs`` lay them out without the lending); a lent agent is
where the default scene had it, which is where its anchor points up to that scene's layout draw.

Exposure, measured (nano world, seed 0, train, 8,000 frames, 550 scenes; ``causalvad generate
--out O --preset nano --splits train --workers 1 decorrelated=true``, then ``causalvad
world-stats NANO --compare O``). Exposure is ``<cause>_brakes`` of ``world.exposure`` (the expert
brakes with the cause present); ``_alone`` counts the same with no other cause present. Default
world -> fresh-layout oracle -> this oracle, brakes (alone):

  jaywalk               34 (34) ->  23 (23) ->  35 (35)     noise 43 % / 55 % / 15 %
  lead_braking          42 (36) ->  45 (38) ->  49 (40)     noise 31 % / 39 % / 17 %
  cut_in                26 (26) ->  32 (30) ->  19 (19)     noise 38 % / 42 % / 18 %
  crossing_traffic     166 (77) -> 120 (88) -> 117 (86)     noise 17 % / 21 % / 20 %
  crossing_pedestrian  857 (762) -> 776 (739) -> 809 (769)  noise  7 % /  7 % /  3 %

Noise: one standard deviation, as a share of the default count, from a bootstrap over the 550
scenes (2,000 resamples): of the default world's count (what two worlds of different seeds
differ by, times about 1.4), then of the oracle - default difference resampling the scenes
paired (common random numbers), for each oracle. So: the jaywalker and crossing pedestrians are
kept within 10 % (pedestrians alone +1 %); the braking lead (+17 %) and the cut-in (-27 %) are
within 1.5 paired standard deviations of an 8-16-scene count: the default scene's car, on a new
road, meets an ego that slows for that road's turns (a cut-in timed before the old junction
arrives while the ego already brakes for the new turn), and a lead that slows for a turn counts
as a braking lead. Crossing traffic is B's own draw (it needs B's junction: 90 -> 82 scenes), so
its count moves by a fresh draw's noise, and its brakes-present count also loses the default
world's pedestrians crossing at the same junction's crosswalks (present - alone: 89 -> 31
frames): that co-occurrence is carried by the junction's paint, a map correlate this oracle
removes, so for crossing traffic the alone count (+12 %) is the one kept. The correlates are
gone: P(pedestrian | crosswalk) 0.774 -> 0.392 against 0.061 -> 0.413 without one, P(cones |
barriers) 1.000 -> 0.000.

What stays correlated, on purpose: crossing traffic with junctions (it needs one); pedestrians
on B's real crosswalks only by chance (independent placement); turns with junctions and curves
(the road); the causes with each other as in the default world (A's joint law), which is no
map correlate.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from causalvad.world.config import TRAIN_SPLITS, WorldConfig
from causalvad.world.latents import Latents, draw_latents
from causalvad.world.paths import Path
from causalvad.world.roads import JUNCTION_HALF, LANE_WIDTH, junction_road
from causalvad.world.scenario import (
    FUTURE_S,
    HISTORY_S,
    Scene,
    build_scene,
    first_conflict,
)

JUNCTIONS = ("intersection", "t_junction")


def _reach(rng: np.random.Generator, cruise: float, num_frames: int, maneuver: str) -> float:
    """build_scene's distance (m) from the ego's start to its junction box / bend: a share
    ``frac`` of the cruise distance, early for turns (the expert slows down for them)."""
    total = HISTORY_S + (num_frames - 1) * 0.5 + FUTURE_S
    frac = rng.uniform(0.05, 0.3) if maneuver != "straight" else rng.uniform(0.3, 0.6)
    return float(cruise * total * frac * 0.85)


def _junction_anchor(rng: np.random.Generator, causes: Latents) -> float:
    """Where ``causes``' own junction centre lay (m along the route from the ego's start), its
    reach drawn for ``causes``' own manoeuvre: the lead timed its braking to that junction."""
    return float(JUNCTION_HALF + _reach(rng, causes.cruise, causes.num_frames, causes.maneuver))


def _crosswalk_anchors(rng: np.random.Generator, causes: Latents, maneuver: str) -> tuple | None:
    """Where ``causes``' own road had its crosswalks, in metres along its route from the ego's
    start, as ``build_scene`` lays them out (a crosswalk off that route: None), or None without
    one. The reach is drawn for the scene's own ``maneuver``: a turning scene reaches its turn
    early, where the ego slows down, and the crossings are timed to the ego's cruise, so on
    the nano world this keeps the crossing pedestrians' exposure (causes' manoeuvre: -21 %)."""
    junction = causes.road_type in JUNCTIONS
    if not (junction or causes.midblock_crosswalk):
        return None
    reach = _reach(rng, causes.cruise, causes.num_frames, maneuver)
    if not junction:  # a mid-block crossing, a share u of the reach back from the road origin / bend
        u = rng.uniform(0.3, 0.7) if causes.road_type == "curve" else rng.uniform(0.0, 0.6)
        return (float(reach * (1.0 - u)),)
    road = junction_road(0.0, causes.arms)
    route = road.routes[causes.maneuver]
    s0 = float(route.project(np.array([0.0, 0.0]))[0]) - JUNCTION_HALF - reach
    places = []
    for cw in road.crosswalks:  # in the road's order: build_scene's "ahead[0]" is the first on the route
        s_cw, d_cw = route.project(cw.centre)
        places.append(float(s_cw) - s0 if abs(float(d_cw)) < 4 else None)
    return tuple(places)


def exposure_latents(rng: np.random.Generator, cfg: WorldConfig, split: str, num_frames: int) -> Latents:
    """The latents of one exposure-preserving oracle scene of ``split`` (``train`` or ``val``).

    Consumes two ``draw_latents`` draws (causes A, then map B) and then at most three uniforms
    for the anchors, so it depends only on the rng state. See the module docstring.
    """
    if split not in TRAIN_SPLITS:
        raise ValueError(f"decorrelated latents are drawn for the splits {', '.join(TRAIN_SPLITS)} only, got split {split!r} "
                         "(the counterfactual suites keep their own draws)")
    causes = draw_latents(rng, cfg, split, num_frames)
    road = draw_latents(rng, cfg, split, num_frames)
    brake_at_anchor = bool(causes.lead_braking and causes.event_at_junction)
    cross_at_anchor = bool(causes.pedestrians and causes.ped_at_crosswalk)
    junction_m = _junction_anchor(rng, causes) if brake_at_anchor else None
    crosswalks_m = _crosswalk_anchors(rng, causes, road.maneuver) if cross_at_anchor else None
    crossing = bool(road.crossing_traffic and road.road_type in JUNCTIONS)
    return dataclasses.replace(
        causes,
        road_type=road.road_type, maneuver=road.maneuver, arms=road.arms, midblock_crosswalk=road.midblock_crosswalk,
        coupled=False,  # build_scene: cones get their own stretch of road, apart from the barriers
        ped_at_crosswalk=False,  # A's crosswalk pedestrians cross at the anchor instead
        event_at_junction=False,  # never timed to B's junction: A's timing goes by the anchor
        crossing_traffic=crossing,
        lead_braking=bool(causes.lead_braking),
        barriers=bool(road.barriers), construction_vehicle=bool(road.construction_vehicle),
        anchor_junction_m=junction_m, anchor_crosswalks_m=crosswalks_m,
        brake_at_anchor=brake_at_anchor and junction_m is not None,
        cross_at_anchor=cross_at_anchor and crosswalks_m is not None,
    )


CAUSE_ROLES = ("lead", "cut_in", "jaywalker", "pedestrian")  # the agents the default scene lends the oracle's
BLOCK_M = 12.0  # a map-draw vehicle this close (m, along the route, same lane) to a lent vehicle is dropped


def exposure_scene(rng: np.random.Generator, cfg: WorldConfig, split: str, num_frames: int) -> Scene:
    """One exposure-preserving oracle scene: ``exposure_latents`` laid out by ``build_scene``
    on the map draw B, with its cause agents replaced by the default world's very agents.

    The rng's state on entry is the default world's state before it draws this scene's
    latents; a copy of it draws them again and lays out the default scene (the same scene the
    default world simulates), whose lead, cut-in, jaywalker and route-crossing pedestrians are
    moved onto B's route at the same arclength from the ego's start and the same lateral offset,
    with their own speed schedules (``_lend_causes``). The ego starts at the default scene's
    speed (it was set by that lead). Consumes exactly what ``exposure_latents`` and one
    ``build_scene`` consume from ``rng``.
    """
    replay = copy.deepcopy(rng)  # the default world's stream: same latents, same layout draws
    latents = exposure_latents(rng, cfg, split, num_frames)
    scene = build_scene(rng, cfg, latents)
    default = build_scene(replay, cfg, draw_latents(replay, cfg, split, num_frames))
    return _lend_causes(scene, default)


def _lend_causes(scene: Scene, default: Scene) -> Scene:
    """``scene`` with its cause agents (``CAUSE_ROLES``) replaced by ``default``'s, moved from
    ``default``'s route to ``scene``'s in route coordinates (arclength from the ego's start,
    lateral offset); map-draw vehicles of the same lane within ``BLOCK_M`` of a lent one are
    dropped, and the ego and its followers start at ``default``'s speed."""
    shift = scene.s0 - default.s0
    lent = []
    for sp in default.specs:
        if sp.role in ("lead", "cut_in"):  # on the route's lanes: the same arclength ahead of the ego
            lent.append(dataclasses.replace(sp, path=scene.route, s0=sp.s0 + shift))
        elif sp.role in ("jaywalker", "pedestrian"):
            s_path, s_route = first_conflict(sp.path, default.route)
            if s_path is None:  # walks a crosswalk off the route: it never crossed the ego's way
                continue
            _, d_ends = default.route.project(sp.path.points[[0, -1]])
            ends, _ = scene.route.pose(np.full(2, s_route + shift), d_ends)  # across the route, where it crossed
            lent.append(dataclasses.replace(sp, path=Path(ends, spacing=0.25)))
    lanes = [(sp.group, round(sp.d0 / LANE_WIDTH), sp.s0) for sp in lent if sp.role in ("lead", "cut_in")]

    def blocked(sp):
        return sp.path is scene.route and any(
            g == sp.group and lane == round(sp.d0 / LANE_WIDTH) and abs(s - sp.s0) < BLOCK_M for g, lane, s in lanes)

    specs = [sp for sp in scene.specs if sp.role not in CAUSE_ROLES and not blocked(sp)]
    followers = [dataclasses.replace(sp, v0=float(default.v0)) for sp in scene.followers]
    return dataclasses.replace(scene, v0=float(default.v0), specs=specs + lent, followers=followers)
