"""Event metrics: does the plan brake when the expert brakes, and only then?

Every function is pure over arrays. Positions are ego-frame (x right, y forward, m) at
t = 0.5 ... 3.0 s, (N, 6, 2); the current speed is ``‖ego_status[0:2]‖`` (m/s).

Speeds along a trajectory: ``v_0`` = the current speed, ``v_k = ‖p_k − p_{k−1}‖ / 0.5 s`` for
k = 1 … 6 with ``p_0 = (0, 0)`` (the ego at t = 0). Accelerations ``a_k = (v_k − v_{k−1}) / 0.5 s``.

* A trajectory *brakes* when ``v_0 − min_k v_k > decel_threshold`` (1.0 m/s, the world's
  ``decel_threshold``); the same rule for the plan and for the expert future.
* A *key frame* is one where the expert brakes or its acceleration changes sign
  (``a_k · a_{k+1} < 0`` for some k with both ``|a| > accel_eps``, 0.5 m/s²): the frames where
  imitating "keep doing what you did" fails.
* brake recall = P(plan brakes | expert brakes); false-brake rate = P(plan brakes | expert does
  not); balanced event score = (recall + 1 − false-brake rate) / 2; key-frame L2 = mean over key
  frames of the per-frame L2 (mean over the 6 steps of ‖plan_t − expert_t‖, m).

Only frames whose expert future is complete (all six ``ego_future_mask`` steps) count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.geometry import FUTURE_STEPS, STEP_S


@dataclass(frozen=True)
class EventConfig:
    decel_threshold: float = 1.0  # m/s, the world's: speed drop over the 3 s future that counts as braking
    accel_eps: float = 0.5        # m/s^2: smaller accelerations are noise, their sign does not count


def _check_traj(name: str, traj: np.ndarray) -> np.ndarray:
    traj = np.asarray(traj, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[1:] != (FUTURE_STEPS, 2):
        raise ValueError(f"events: {name} has shape {traj.shape}, expected (N, {FUTURE_STEPS}, 2)")
    return traj


def step_speeds(traj: np.ndarray, current_speed: np.ndarray) -> np.ndarray:
    """(N, 6, 2) m, (N,) m/s -> (N, 7) m/s: v_0 (the current speed), v_1 … v_6."""
    traj = _check_traj("trajectory", traj)
    points = np.concatenate([np.zeros((len(traj), 1, 2)), traj], axis=1)
    v = np.linalg.norm(np.diff(points, axis=1), axis=-1) / STEP_S
    return np.concatenate([np.asarray(current_speed, dtype=np.float64)[:, None], v], axis=1)


def brakes(traj: np.ndarray, current_speed: np.ndarray, cfg: EventConfig = EventConfig()) -> np.ndarray:
    """(N,) bool: v_0 − min_{k≥1} v_k > decel_threshold."""
    v = step_speeds(traj, current_speed)
    return v[:, 0] - v[:, 1:].min(axis=1) > cfg.decel_threshold


def accel_sign_change(traj: np.ndarray, current_speed: np.ndarray, cfg: EventConfig = EventConfig()) -> np.ndarray:
    """(N,) bool: some a_k · a_{k+1} < 0 with |a_k|, |a_{k+1}| > accel_eps (k = 1 … 5)."""
    a = np.diff(step_speeds(traj, current_speed), axis=1) / STEP_S  # (N, 6): a_1 … a_6
    strong = np.abs(a) > cfg.accel_eps
    flips = (a[:, :-1] * a[:, 1:] < 0) & strong[:, :-1] & strong[:, 1:]
    return flips.any(axis=1)


def frame_l2(plan: np.ndarray, expert: np.ndarray) -> np.ndarray:
    """(N,) m: mean over the 6 steps of ‖plan_t − expert_t‖."""
    return np.linalg.norm(_check_traj("plan", plan) - _check_traj("expert", expert), axis=-1).mean(axis=1)


def event_arrays(plan: np.ndarray, expert: np.ndarray, current_speed: np.ndarray, expert_mask: np.ndarray | None = None,
                 cfg: EventConfig = EventConfig()) -> dict[str, np.ndarray]:
    """The per-frame arrays every event metric is made of, each (N,):
    plan_brakes, expert_brakes, key (bool), l2 (m), valid (complete expert future)."""
    plan, expert = _check_traj("plan", plan), _check_traj("expert", expert)
    if len(plan) != len(expert) or len(current_speed) != len(plan):
        raise ValueError(f"events: {len(plan)} plans, {len(expert)} expert futures and {len(current_speed)} speeds")
    expert_brakes = brakes(expert, current_speed, cfg)
    valid = np.ones(len(plan), bool) if expert_mask is None else np.asarray(expert_mask, bool).all(axis=1)
    return {
        "plan_brakes": brakes(plan, current_speed, cfg),
        "expert_brakes": expert_brakes,
        "key": expert_brakes | accel_sign_change(expert, current_speed, cfg),
        "l2": frame_l2(plan, expert),
        "valid": valid,
    }


def event_metrics(arrays: dict[str, np.ndarray]) -> dict:
    """Point values and frame counts from ``event_arrays``' output (NaN where a count is 0)."""
    valid = arrays["valid"]
    pb, eb, key = arrays["plan_brakes"] & valid, arrays["expert_brakes"] & valid, arrays["key"] & valid
    n_brake, n_calm, n_key = int(eb.sum()), int((valid & ~eb).sum()), int(key.sum())
    recall = float((pb & eb).sum() / n_brake) if n_brake else float("nan")
    false_brake = float((pb & ~eb).sum() / n_calm) if n_calm else float("nan")
    return {
        "brake_recall": recall, "false_brake_rate": false_brake,
        "balanced_event_score": (recall + 1.0 - false_brake) / 2.0,
        "keyframe_l2": float(arrays["l2"][key].mean()) if n_key else float("nan"),
        "num_frames": int(valid.sum()), "num_expert_brakes": n_brake, "num_expert_calm": n_calm, "num_key_frames": n_key,
    }
