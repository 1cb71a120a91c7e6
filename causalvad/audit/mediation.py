"""Which planning site carries a planner's response to an intervention (issue 10, item 9).

For each pair (factual, do(X=x)) of a ``causalvad interventions`` split, plans (6, 2) m in the
ego frame both arms share:

  expert_response ‖expert(do) − expert(factual)‖, mean over the 6 steps (m): the scale to reach
  response        ‖plan(do) − plan(factual)‖, mean over the 6 steps (m), as ``responses.pair_arrays``
  held_agents     the same, with the queries entering ``agents_before_planning`` held at the
                  factual arm's (every call of the site) while the rest of the model sees do(X=x)
  held_map        the same for ``map_before_planning``
  carried_by_S    1 − Σ held_S / Σ response over the pairs: the share of the response that goes
                  away when site S cannot see the intervention (1: S carries all of it; 0: none)

What neither site carries reaches the plan through what the sites do not hold: the key positions
of the planning attention (the predicted boxes' centres and the map polylines' points) and the
class scores that select keys; ego status and command are the same in both arms. The two shares
need not add up to 1, because the planning attention mixes the sites nonlinearly.

A planner that reads the agent causes answers a jaywalker or a braking lead with a response of
the expert's size (``pairs/*/expert_response``) and ``carried_by_agents`` near 1. Pairs are
independent scenes, so the 95 % intervals resample pairs (``eval/bootstrap.py``). The model is reached
only through its sites (``reliance.py``).
"""

from __future__ import annotations

import numpy as np

from causalvad.eval.bootstrap import Estimand, interval, ratio

MEDIATION_KEYS = ("expert_response", "response", "held_agents", "held_map", "carried_by_agents", "carried_by_map")


def site_mediation(model, store, where: str = "the pair split", progress: bool = False) -> dict:
    """Per-pair arrays over one pair split: pair_id (P,) and expert_response, response, held_agents,
    held_map (P,) m."""
    from causalvad.audit.reliance import (  # heavy: torch
        SITE_OF,
        displacement,
        plans_with_site_inputs,
        record_site_inputs,
    )
    from causalvad.world.pairs_store import pair_index  # heavy: scipy, shapely

    samples = [store[i] for i in range(len(store))]
    ids, factual, intervened = pair_index(samples, where)
    clean, banks = record_site_inputs(model, store, progress=progress)
    source = np.arange(len(store))
    source[intervened] = factual  # the intervened arm reads its factual partner's queries at the held site
    base = clean["plan"][factual]
    expert = np.stack([s.ego_future for s in samples])
    out = {"pair_id": ids, "expert_response": displacement(expert[factual], expert[intervened]),
           "response": displacement(base, clean["plan"][intervened])}
    for target in SITE_OF:
        held = plans_with_site_inputs(model, store, target, banks[target], source, progress=progress)
        out[f"held_{target}"] = displacement(base, held[intervened])
    return out


def summarize_mediation(arrays: dict, replicates: int = 1000, seed: int = 0) -> dict:
    """{'pairs': P, key: {'value', 'ci'}} for every key of ``MEDIATION_KEYS`` (bootstrap over pairs)."""
    response = np.asarray(arrays["response"], np.float64)
    n_boot = replicates if len(response) > 1 else 0
    out: dict = {"pairs": int(len(response))}
    if not len(response):
        return out | {key: {"value": float("nan"), "ci": [float("nan"), float("nan")]} for key in MEDIATION_KEYS}

    def keep(est) -> dict:
        e = interval(est, n_boot=n_boot, seed=seed)
        return {"value": e["value"], "ci": [np.nan if c is None else c for c in e["ci"]]}

    for key in ("expert_response", "response", "held_agents", "held_map"):
        out[key] = keep(ratio(arrays[key]))
    for target in ("agents", "map"):
        held = np.asarray(arrays[f"held_{target}"], np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            per_pair = np.where(response > 0, held / response, np.nan)
        # Σ held / Σ response as the weighted mean of held / response with weights response
        out[f"carried_by_{target}"] = keep(Estimand(((per_pair[None], response[None]),), (-1.0,), offset=1.0))
    return out
