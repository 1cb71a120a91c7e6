"""Bench2Drive-style driving score and success rate (pure functions on route records).

Per route: ``DS = 100 x RC x prod(penalty of each infraction)`` with the penalties

    collision with a pedestrian 0.50, with a vehicle 0.60, with a static object 0.65,
    scenario timeout 0.70

(CARLA leaderboard 2.0 / Bench2Drive; red lights and stop signs do not exist in the world).
RC, route completion in [0, 1], is the progress along the route made *on the road* divided by
the route's length (CARLA leaves the distance driven off-road out of RC the same way; off-road
episodes are listed as infractions without a penalty). Success: RC >= ``COMPLETE_RC`` and no
infraction at all (penalised or off-road). A route deviation (ending the route) leaves RC where
it was. The multi-ability success rate of an ability is the success rate over the routes that
test it (``routes.ABILITIES``).
"""

from __future__ import annotations

import math

import numpy as np

PENALTIES = {"collision_pedestrian": 0.50, "collision_vehicle": 0.60, "collision_static": 0.65, "scenario_timeout": 0.70}
UNPENALISED = ("off_road", "route_deviation")
COMPLETE_RC = 0.99  # the goal is reached within 1 % of the route (a car never stops on a line)


def route_score(route_completion: float, infractions: list[dict]) -> dict:
    """{'ds' 0..100, 'rc' 0..1, 'penalty', 'success'} of one route; infractions [{'kind': ...}]."""
    rc = float(route_completion)
    if not math.isfinite(rc) or not 0.0 <= rc <= 1.0 + 1e-9:
        raise ValueError(f"route_completion is {route_completion!r}; expected a number in [0, 1]")
    penalty = 1.0
    for inf in infractions:
        kind = inf.get("kind")
        if kind in PENALTIES:
            penalty *= PENALTIES[kind]
        elif kind not in UNPENALISED:
            raise ValueError(f"infraction kind {kind!r}; expected one of {', '.join(list(PENALTIES) + list(UNPENALISED))}")
    rc = min(rc, 1.0)
    return {"ds": 100.0 * rc * penalty, "rc": rc, "penalty": penalty,
            "success": bool(rc >= COMPLETE_RC and not infractions)}


def aggregate(records: list[dict], abilities: tuple = ()) -> dict:
    """Means over routes: driving_score (0..100), route_completion, success_rate (0..1), the
    infractions per kind (count per route), and per ability the success rate and route count."""
    if not records:
        return {"num_routes": 0}
    out = {
        "num_routes": len(records),
        "driving_score": float(np.mean([r["ds"] for r in records])),
        "route_completion": float(np.mean([r["rc"] for r in records])),
        "success_rate": float(np.mean([r["success"] for r in records])),
        "mean_penalty": float(np.mean([r["penalty"] for r in records])),
    }
    kinds = list(PENALTIES) + list(UNPENALISED)
    out["infractions_per_route"] = {k: float(np.mean([sum(i["kind"] == k for i in r["infractions"]) for r in records]))
                                    for k in kinds}
    out["abilities"] = {}
    for ability in abilities:
        having = [r for r in records if ability in r.get("abilities", [])]
        out["abilities"][ability] = {"num_routes": len(having),
                                     "success_rate": float(np.mean([r["success"] for r in having])) if having else None}
    return out
