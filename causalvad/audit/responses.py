"""Pair metrics: how a planner's plan moves under do(X = x), against how the expert's moves.

Pure functions over arrays. For P pairs, plans and expert futures of both arms are (P, 6, 2),
ego-frame metres; both arms share the ego frame, so differences are meaningful.
``Δplan_t = plan_intervened_t − plan_factual_t`` and ``Δexpert_t`` the same for the expert future.

Per pair (P,), in metres:
  plan_response    mean_t ‖Δplan_t‖
  expert_response  mean_t ‖Δexpert_t‖
  response_error   mean_t ‖Δplan_t − Δexpert_t‖

Per intervention (averaged over pairs):
  causal    response error (m, ideal 0) and response ratio = mean over pairs of
            plan_response / expert_response (ideal 1); pairs whose expert barely responds
            (expert_response < ``min_expert_response``, 0.1 m) are left out of the ratio (their
            ratio is unbounded) and counted.
  spurious  spurious sensitivity = mean plan_response (m, ideal 0): the expert's response is 0 by
            construction, so any movement of the plan is reliance on the correlate.
"""

from __future__ import annotations

import numpy as np

from causalvad.geometry import FUTURE_STEPS

MIN_EXPERT_RESPONSE_M = 0.1  # m: below this a ratio's denominator is noise


def _check(name: str, x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (FUTURE_STEPS, 2):
        raise ValueError(f"pair metrics: {name} has shape {x.shape}, expected (P, {FUTURE_STEPS}, 2)")
    return x


def pair_arrays(plan_factual, plan_intervened, expert_factual, expert_intervened) -> dict[str, np.ndarray]:
    """Per-pair arrays (P,), metres: plan_response, expert_response, response_error."""
    pf, pi = _check("plan_factual", plan_factual), _check("plan_intervened", plan_intervened)
    ef, ei = _check("expert_factual", expert_factual), _check("expert_intervened", expert_intervened)
    if not len(pf) == len(pi) == len(ef) == len(ei):
        raise ValueError(f"pair metrics: arm counts differ ({len(pf)}, {len(pi)}, {len(ef)}, {len(ei)})")
    d_plan, d_expert = pi - pf, ei - ef
    return {
        "plan_response": np.linalg.norm(d_plan, axis=-1).mean(axis=1),
        "expert_response": np.linalg.norm(d_expert, axis=-1).mean(axis=1),
        "response_error": np.linalg.norm(d_plan - d_expert, axis=-1).mean(axis=1),
    }


def ratio_mask(expert_response: np.ndarray, min_expert_response: float = MIN_EXPERT_RESPONSE_M) -> np.ndarray:
    """(P,) bool: the pairs whose response ratio is defined."""
    return np.asarray(expert_response) >= min_expert_response


def response_ratio(arrays: dict[str, np.ndarray], min_expert_response: float = MIN_EXPERT_RESPONSE_M) -> np.ndarray:
    """(P,) plan_response / expert_response; NaN where the ratio is not defined."""
    ok = ratio_mask(arrays["expert_response"], min_expert_response)
    out = np.full(len(ok), np.nan)
    out[ok] = arrays["plan_response"][ok] / arrays["expert_response"][ok]
    return out


def causal_metrics(arrays: dict[str, np.ndarray], min_expert_response: float = MIN_EXPERT_RESPONSE_M) -> dict:
    ratio = response_ratio(arrays, min_expert_response)
    n_ratio = int(np.isfinite(ratio).sum())
    return {
        "response_error": float(arrays["response_error"].mean()) if len(ratio) else float("nan"),
        "response_ratio": float(np.nanmean(ratio)) if n_ratio else float("nan"),
        "num_pairs": len(ratio), "num_ratio_pairs": n_ratio,
    }


def spurious_metrics(arrays: dict[str, np.ndarray]) -> dict:
    n = len(arrays["plan_response"])
    return {"spurious_sensitivity": float(arrays["plan_response"].mean()) if n else float("nan"), "num_pairs": n}
