"""Bench2Drive-style driving score and success rate (pure functions on route records).

Per route: ``DS = 100 x RC x prod(penalty of each infraction) x (1 - outside share)`` with the
penalties (CARLA leaderboard 2.0 / Bench2Drive's ``statistics_manager``; red lights and stop
signs do not exist in the world)

    collision with a pedestrian 0.50, with a vehicle 0.60, with a static object 0.65,
    scenario timeout 0.70 (the legacy profile's blocked rule only)

RC, route completion in [0, 1], is the progress along the route divided by the route's length.
Which infractions occur and what RC counts follow the route's ``DrivingRules``
(``sim.infractions``): under ``bench2drive`` the progress made outside the route lanes counts
towards RC (as in CARLA) and its share of the route's length, ``outside_share``, scales the
penalty by (1 - share); under ``legacy`` that progress is left out of RC instead (a rule of
this package, not CARLA's) and off-road episodes carry no penalty. Route deviations, blocking
(``vehicle_blocked``), the route clock (``route_timeout``) and wrong-direction episodes carry
no penalty of their own (the latter's distance is in the outside share). Success: RC >=
``COMPLETE_RC`` and no infraction at all. The multi-ability success rate of an ability is the
success rate over the routes that test it (``routes.ABILITIES``).
"""

from __future__ import annotations

import math

import numpy as np

PENALTIES = {"collision_pedestrian": 0.50, "collision_vehicle": 0.60, "collision_static": 0.65, "scenario_timeout": 0.70}
UNPENALISED = ("off_road", "route_deviation")
UNPENALISED_BENCH2DRIVE = ("wrong_direction", "vehicle_blocked", "route_timeout")
COMPLETE_RC = 0.99  # the goal is reached within 1 % of the route (a car never stops on a line)


def infraction_kinds(rules=None) -> list[str]:
    """The infraction kinds a profile can record (the legacy list when ``rules`` is legacy)."""
    legacy = rules is not None and getattr(rules, "name", None) == "legacy"
    return list(PENALTIES) + list(UNPENALISED) + ([] if legacy else list(UNPENALISED_BENCH2DRIVE))


def route_score(route_completion: float, infractions: list[dict], outside_share: float = 0.0) -> dict:
    """{'ds' 0..100, 'rc' 0..1, 'penalty', 'success'} of one route; infractions [{'kind': ...}];
    ``outside_share`` in [0, 1]: the route's share progressed outside the lanes (bench2drive)."""
    rc = float(route_completion)
    if not math.isfinite(rc) or not 0.0 <= rc <= 1.0 + 1e-9:
        raise ValueError(f"route_completion is {route_completion!r}; expected a number in [0, 1]")
    share = float(outside_share)
    if not math.isfinite(share) or not 0.0 <= share <= 1.0:
        raise ValueError(f"outside_share is {outside_share!r}; expected a number in [0, 1]")
    penalty = 1.0
    known = infraction_kinds()
    for inf in infractions:
        kind = inf.get("kind")
        if kind in PENALTIES:
            penalty *= PENALTIES[kind]
        elif kind not in known:
            raise ValueError(f"infraction kind {kind!r}; expected one of {', '.join(known)}")
    penalty *= 1.0 - share
    rc = min(rc, 1.0)
    return {"ds": 100.0 * rc * penalty, "rc": rc, "penalty": penalty,
            "success": bool(rc >= COMPLETE_RC and not infractions)}


def aggregate(records: list[dict], abilities: tuple = (), rules=None) -> dict:
    """Means over routes: driving_score (0..100), route_completion, success_rate (0..1), the
    infractions per kind (count per route; the kinds ``rules`` can record), and per ability the
    success rate and route count."""
    if not records:
        return {"num_routes": 0}
    out = {
        "num_routes": len(records),
        "driving_score": float(np.mean([r["ds"] for r in records])),
        "route_completion": float(np.mean([r["rc"] for r in records])),
        "success_rate": float(np.mean([r["success"] for r in records])),
        "mean_penalty": float(np.mean([r["penalty"] for r in records])),
    }
    out["infractions_per_route"] = {k: float(np.mean([sum(i["kind"] == k for i in r["infractions"]) for r in records]))
                                    for k in infraction_kinds(rules)}
    out["abilities"] = {}
    for ability in abilities:
        having = [r for r in records if ability in r.get("abilities", [])]
        out["abilities"][ability] = {"num_routes": len(having),
                                     "success_rate": float(np.mean([r["success"] for r in having])) if having else None}
    return out
