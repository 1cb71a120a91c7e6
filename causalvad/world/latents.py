"""The structural causal model of a scene, first half: its latent variables, drawn per split.

Latents drawn per scene (``Latents``): road type and manoeuvre, traffic density, weather,
cruise speed, which events happen (lead braking, crossing traffic, pedestrians, jaywalking,
cut-in, construction zone with barriers / cones / construction vehicle).

What each confounder knob k in [0, 1] does in ``train``/``val`` (the expert never reads them):

* ``ego_inertia``: with probability 0.8*(1-k) the ego starts away from its equilibrium speed
  (v0 = cruise * U(0, 1.3)); at k=1 it starts in equilibrium (cruise, or the lead's speed at
  the expert's IDM gap). Speed-changing situations become rarer: braking events are drawn
  with their probability times (1 - 0.4k) (junction and mid-block alike) and construction
  zones with probability 0.2*(1 - 0.75k).
* ``straight_bias``: probability of a turning scene = 0.35 + 0.55*(1-k) (turns: intersections,
  T-junctions, sharp curves), so about 75 % straight commands at k=1 and about a third at k=0.
* ``intersection_decel``: probability of a braking event is 0.35 + 0.5*k in scenes with a
  junction and 0.35*(1-0.85k) elsewhere (times the ego-inertia factor); with probability k the event is placed at the
  junction (crossing traffic 60 %, the lead braking before the junction 40 %), otherwise it
  is the lead braking at a random time; mid-block crosswalks appear with probability
  0.3*(1-0.8k).
* ``co_occurrence``: with probability k the scene is "coupled": pedestrians appear with
  probability 0.8 where there is a crosswalk (and cross at it) and 0.05 where there is none,
  and a construction zone (probability 0.2, times the ego-inertia factor) holds both barriers
  and cones; otherwise pedestrians appear with probability 0.4 either way, at places that
  ignore crosswalks, and barriers and cones are drawn independently (same probability each)
  at independent places.
* ``map_inertia``: a cut-in happens with probability 0.03 + 0.32*(1-k) and any other vehicle
  on a two-lane road changes lanes with probability 0.25*(1-k).

Counterfactual suites keep the train knobs but force one cause and remove its usual company;
every suite starts the ego in equilibrium so that its history says "constant speed":

* ``cf_empty_intersection``: junctions driven straight with no crossing traffic, no lead
  braking, no pedestrians, no cut-in, no zone (nothing to yield to).
* ``cf_midblock_brake``: straight or gently curved roads, a lead car that brakes mid-block.
* ``cf_jaywalk``: mid-block, no crosswalk, a pedestrian crossing ahead of the ego.
* ``cf_cones_alone``: a construction zone of cones only (no barriers, no construction vehicle).
* ``cf_cut_in``: a car cuts in ahead of the ego (straight or curved roads).

``world.scenario.build_scene`` turns the latents into road, route and agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.world.config import WorldConfig

DENSITIES = ("low", "medium", "high")


@dataclass
class Latents:
    """The scene-level latent variables (see the module docstring)."""

    split: str
    road_type: str
    maneuver: str  # straight / left / right (the route the command implies)
    arms: tuple
    density: str
    weather: float
    cruise: float
    equilibrium_start: bool
    midblock_crosswalk: bool
    coupled: bool  # co-occurrence regime drawn for this scene
    pedestrians: bool
    ped_at_crosswalk: bool
    jaywalk: bool
    lead_braking: bool
    event_at_junction: bool  # the braking event is placed at the junction (else anywhere)
    crossing_traffic: bool
    cut_in: bool
    barriers: bool
    cones: bool
    construction_vehicle: bool
    num_frames: int
    # The exposure-preserving oracle only (``world.oracle_exposure``; unset everywhere else):
    # where the drawn causes' own road had its junction centre and its crosswalks, in metres
    # along the route from the ego's start (a crosswalk off that route: None); the braking lead
    # times its braking to that virtual junction (``brake_at_anchor``) and the pedestrians that
    # would have crossed at those crosswalks cross the route there (``cross_at_anchor``), with
    # no junction and no paint on the map.
    anchor_junction_m: float | None = None
    anchor_crosswalks_m: tuple | None = None
    brake_at_anchor: bool = False
    cross_at_anchor: bool = False

    def as_context(self) -> dict:
        # The oracle's anchor flags enter the context only when true and its distances never,
        # so the default world's frames (and shard bytes) stay as they were.
        return {f"scene_{k}": v for k, v in self.__dict__.items()
                if k not in ("split", "road_type", "arms", "num_frames", "density", "weather", "maneuver",
                             "anchor_junction_m", "anchor_crosswalks_m")
                and not (k in ("brake_at_anchor", "cross_at_anchor") and not v)}


MIDBLOCK_SUITES = ("cf_midblock_brake", "cf_jaywalk", "cf_cut_in")  # their cause happens away from junctions


def junction_share(cfg: WorldConfig) -> float:
    """P(road_type is a junction) in ``draw_latents``'s train/val draw (its road-type branches)."""
    p_turn = 0.35 + 0.55 * (1 - cfg.straight_bias)
    return p_turn * (0.45 + 0.30) + (1 - p_turn) * (0.25 + 0.10)


def midblock_crosswalk_share(cfg: WorldConfig) -> float:
    """P(a mid-block crosswalk | a mid-block road) in ``draw_latents``'s train/val draw."""
    return 0.3 * (1 - 0.8 * cfg.intersection_decel)


def draw_choice(rng, options, probs=None):
    return options[int(rng.choice(len(options), p=probs))]


def draw_latents(rng: np.random.Generator, cfg: WorldConfig, split: str, num_frames: int) -> Latents:
    """Draw the latents of one scene of ``split`` (train/val distribution or a counterfactual suite)."""
    ei, sb, ide, co, mi = cfg.ego_inertia, cfg.straight_bias, cfg.intersection_decel, cfg.co_occurrence, cfg.map_inertia
    turn_scene = rng.random() < 0.35 + 0.55 * (1 - sb)
    if split == "cf_empty_intersection":
        turn_scene = False
    if split in MIDBLOCK_SUITES:
        turn_scene = turn_scene and rng.random() < 0.5  # curves only: these suites stay mid-block
    if turn_scene:
        maneuver = draw_choice(rng, ("left", "right"))
        road_type = draw_choice(rng, ("intersection", "t_junction", "curve"), [0.45, 0.30, 0.25])
    else:
        maneuver = "straight"
        road_type = draw_choice(rng, ("straight", "intersection", "t_junction", "curve"), [0.45, 0.25, 0.10, 0.20])
    if split == "cf_empty_intersection":
        road_type = draw_choice(rng, ("intersection", "t_junction"), [0.7, 0.3])
    if split in MIDBLOCK_SUITES and road_type in ("intersection", "t_junction"):
        road_type = "straight" if maneuver == "straight" else "curve"
    junction = road_type in ("intersection", "t_junction")
    arms: tuple = ()
    if road_type == "intersection":
        arms = ("E", "N", "W", "S")
    elif road_type == "t_junction":
        if maneuver == "straight":
            arms = ("S", "N", draw_choice(rng, ("E", "W")))
        elif rng.random() < 0.5:
            arms = ("E", "W", "S")  # the ego's road ends
        else:
            arms = ("S", "N", "E" if maneuver == "right" else "W")
    density = draw_choice(rng, DENSITIES, [0.3, 0.45, 0.25])
    weather = float(rng.uniform(0.0, cfg.weather_max))
    cruise = float(rng.uniform(8.0, 13.5))
    equilibrium = not (rng.random() < 0.8 * (1 - ei))

    # Braking events: concentrated at junctions, and placed at them, when intersection_decel is on.
    # Ego inertia: fewer speed-changing situations overall (the same factor everywhere, so
    # that it does not tilt the junction / mid-block balance).
    calm_events, calm_zones = 1 - 0.4 * ei, 1 - 0.75 * ei
    p_event = (0.35 + 0.5 * ide if junction else 0.35 * (1 - 0.85 * ide)) * calm_events
    event = rng.random() < p_event
    at_junction = bool(junction and event and rng.random() < ide)
    crossing = bool(at_junction and rng.random() < 0.6)
    lead_braking = bool(event and not crossing)
    midblock_crosswalk = bool(not junction and rng.random() < 0.3 * (1 - 0.8 * ide))
    crosswalk = junction or midblock_crosswalk

    # Co-occurrence: pedestrians with crosswalks, cones with barriers.
    coupled = bool(rng.random() < co)
    if coupled:
        pedestrians = rng.random() < (0.8 if crosswalk else 0.05)
        ped_at_crosswalk = crosswalk
        zone = rng.random() < 0.2 * calm_zones
        barriers, cones = zone, zone
    else:  # independent of crosswalks and of each other, in presence and in place
        pedestrians = rng.random() < 0.4
        ped_at_crosswalk = False
        barriers, cones = rng.random() < 0.2 * calm_zones, rng.random() < 0.2 * calm_zones
    jaywalk = bool(pedestrians and not ped_at_crosswalk and rng.random() < 0.6)
    construction_vehicle = bool(barriers and rng.random() < 0.5)

    # Map inertia: lane changes and cut-ins.
    cut_in = bool(rng.random() < 0.03 + 0.32 * (1 - mi))

    if split.startswith("cf_"):
        equilibrium = True
    if split == "cf_midblock_brake":
        at_junction = False
    if split == "cf_empty_intersection":
        crossing = lead_braking = pedestrians = jaywalk = cut_in = barriers = cones = construction_vehicle = False
        ped_at_crosswalk = False
    elif split == "cf_midblock_brake":
        lead_braking, crossing = True, False
    elif split == "cf_jaywalk":
        midblock_crosswalk = False
        pedestrians = jaywalk = True
        ped_at_crosswalk = False
    elif split == "cf_cones_alone":
        cones, barriers, construction_vehicle = True, False, False
    elif split == "cf_cut_in":
        cut_in = True
    return Latents(split, road_type, maneuver, arms, density, weather, cruise, bool(equilibrium), midblock_crosswalk,
                   coupled, bool(pedestrians), bool(pedestrians and ped_at_crosswalk), jaywalk, lead_braking, at_junction, crossing, cut_in, bool(barriers), bool(cones),
                   construction_vehicle, num_frames)
