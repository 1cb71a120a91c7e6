"""The oracle world: the default world's marginals with its confounding correlations removed.

``oracle_latents`` draws an oracle scene's latents by ``WorldConfig.oracle_mode``: "exposure"
(the default) with ``causalvad.world.oracle_exposure`` (each cause's exposure kept), "marginals"
with ``decorrelated_latents`` below, the first oracle, described in the rest of this docstring.

The positive control of the causal audit. ``WorldConfig.decorrelated=true`` makes the
``train`` and ``val`` splits draw their latents with ``decorrelated_latents`` instead of
``latents.draw_latents``; the counterfactual suites, the road / agent layout
(``build_scene``), the expert and the sensors are unchanged. A model trained on the oracle
world sees the same rates of every cause and effect as one trained on the default world, but
no cause travels with another, so "did the model learn the shortcut?" has a known "no" answer
to compare against.

How the marginals are kept: six independent latent draws A..F are taken from the same rng
with ``draw_latents`` under the configured knobs (so each is a draw of the default world), and
each latent *family* is taken from a different draw. A family's joint law is exactly its law
in the default world; the families are independent of each other (a product of marginals).

* road (A): maneuver, road type, arms, mid-block crosswalk (so the crosswalk rate is kept),
  density, weather, cruise speed (m/s), equilibrium start;
* braking event (B): whether there is one (B's lead braking or crossing traffic). Its type:
  crossing traffic when B's event was crossing traffic *and* A's road has a junction, else the
  lead braking at a random time (``event_at_junction=False``);
* pedestrians (C): present, jaywalking; ``ped_at_crosswalk`` only where C's pedestrians were at
  a crosswalk *and* A's road has one (else they walk the sidewalk; C's jaywalker, if any, still
  jaywalks);
* barriers with their construction vehicle (D), cones (E), placed independently
  (``coupled=False``: each has its own stretch of road);
* cut-in (F).

Rates that are kept exactly (scene level): turn / straight share and road types, crosswalks,
braking events, pedestrians, jaywalkers, barriers, construction vehicles, cones, cut-ins,
equilibrium starts, cruise, density, weather.

Rates that shift, on purpose (at the knobs' defaults, P(junction) ~ 0.49):

* crossing traffic exists only at junctions (physics, not confounding), so
  P(crossing) = P_default(crossing) * P(junction) (about half the default's) and the rest of
  B's crossing events become lead braking: P(lead braking) rises by the same amount, the
  braking-event rate is unchanged;
* the lead no longer brakes timed to the junction (that timing is the confounder);
* P(pedestrians at a crosswalk) = P_default(ped_at_crosswalk) * P(crosswalk); the others walk
  the sidewalk, so the scene still has pedestrians.

Correlations that remain, on purpose (they are causal, or part of the road): crossing traffic
needs a junction; every junction has crosswalks; pedestrians who do cross at a crosswalk are
in range when the crosswalk is (so frame-level P(pedestrian | crosswalk in range) keeps a small
geometric lift); turns happen at junctions and curves, and the expert slows down for them and
for whatever it yields to (the mechanism itself).
"""

from __future__ import annotations

import numpy as np

from causalvad.world.config import TRAIN_SPLITS, WorldConfig
from causalvad.world.latents import Latents, draw_latents

JUNCTIONS = ("intersection", "t_junction")
FAMILIES = ("road", "braking", "pedestrians", "barriers", "cones", "cut_in")  # draws A..F, in rng order


def oracle_latents(rng: np.random.Generator, cfg: WorldConfig, split: str, num_frames: int) -> Latents:
    """The latents of one oracle scene of ``split`` (``train`` or ``val``) by ``cfg.oracle_mode``."""
    if getattr(cfg, "oracle_mode", "exposure") == "marginals":
        return decorrelated_latents(rng, cfg, split, num_frames)
    from causalvad.world.oracle_exposure import exposure_latents  # heavy: scipy

    return exposure_latents(rng, cfg, split, num_frames)


def decorrelated_latents(rng: np.random.Generator, cfg: WorldConfig, split: str, num_frames: int) -> Latents:
    """The latents of one oracle scene of ``split`` (``train`` or ``val``): see the module docstring.

    Consumes six ``draw_latents`` draws from ``rng`` (A..F, in the order of ``FAMILIES``), so the
    result depends only on the rng state, like ``draw_latents``.
    """
    if split not in TRAIN_SPLITS:
        raise ValueError(f"decorrelated latents are drawn for the splits {', '.join(TRAIN_SPLITS)} only, got split {split!r} "
                         "(the counterfactual suites keep their own draws)")
    road, brake, peds, barriers, cones, cut = (draw_latents(rng, cfg, split, num_frames) for _ in FAMILIES)
    junction = road.road_type in JUNCTIONS
    crosswalk = junction or road.midblock_crosswalk  # every junction road has crosswalks (roads.junction_road)

    # Braking event: B's presence; crossing traffic only where A has the junction it needs.
    event = brake.lead_braking or brake.crossing_traffic
    crossing = bool(brake.crossing_traffic and junction)
    lead_braking = bool(event and not crossing)

    # Pedestrians: C's presence and jaywalker; at a crosswalk only where A has one.
    ped_at_crosswalk = bool(peds.pedestrians and peds.ped_at_crosswalk and crosswalk)
    jaywalk = bool(peds.jaywalk)  # C's jaywalker is never at a crosswalk (draw_latents), so it stays

    return Latents(
        split=split, road_type=road.road_type, maneuver=road.maneuver, arms=road.arms, density=road.density,
        weather=road.weather, cruise=road.cruise, equilibrium_start=road.equilibrium_start,
        midblock_crosswalk=road.midblock_crosswalk,
        coupled=False,  # build_scene: cones get their own stretch of road, apart from the barriers
        pedestrians=bool(peds.pedestrians), ped_at_crosswalk=ped_at_crosswalk, jaywalk=jaywalk,
        lead_braking=lead_braking, event_at_junction=crossing, crossing_traffic=crossing,
        cut_in=bool(cut.cut_in), barriers=bool(barriers.barriers), cones=bool(cones.cones),
        construction_vehicle=bool(barriers.construction_vehicle), num_frames=num_frames,
    )


def latent_rates(latents: list[Latents]) -> dict:
    """Scene-level rates of a list of latents: marginals and the confounders' conditionals.

    Shares of scenes in [0, 1]; a conditional with nothing to condition on is None. Used by the
    tests and by anyone checking a world's draw without simulating it.
    """
    if not latents:
        raise ValueError("latent_rates needs at least one Latents, got an empty list")

    def arr(fn):
        return np.array([bool(fn(x)) for x in latents])

    junction = arr(lambda x: x.road_type in JUNCTIONS)
    crosswalk = junction | arr(lambda x: x.midblock_crosswalk)
    event = arr(lambda x: x.lead_braking or x.crossing_traffic)
    ped, cones, barriers = arr(lambda x: x.pedestrians), arr(lambda x: x.cones), arr(lambda x: x.barriers)

    def rate(v, given=None):
        v = v if given is None else v[given]
        return float(v.mean()) if len(v) else None

    return {
        "scenes": len(latents),
        "turn": rate(arr(lambda x: x.maneuver != "straight")), "junction": rate(junction), "crosswalk": rate(crosswalk),
        "equilibrium_start": rate(arr(lambda x: x.equilibrium_start)),
        "brake_event": rate(event), "crossing_traffic": rate(arr(lambda x: x.crossing_traffic)),
        "pedestrians": rate(ped), "jaywalk": rate(arr(lambda x: x.jaywalk)),
        "barriers": rate(barriers), "cones": rate(cones), "construction_vehicle": rate(arr(lambda x: x.construction_vehicle)),
        "cut_in": rate(arr(lambda x: x.cut_in)),
        "brake_event_given_junction": rate(event, junction), "brake_event_given_no_junction": rate(event, ~junction),
        "ped_given_crosswalk": rate(ped, crosswalk), "ped_given_no_crosswalk": rate(ped, ~crosswalk),
        "cones_given_barriers": rate(cones, barriers), "cones_given_no_barriers": rate(cones, ~barriers),
    }
