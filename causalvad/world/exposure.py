"""Exposure and onsets: how often each cause acts on the expert, and how often before the ego reacts.

``exposure_stats(data)`` counts key frames of one split from the arrays ``world.stats`` reads
(the frame context and the ego status); ``world-stats`` prints them below its confounder rows,
and ``world-stats --compare`` side by side for two worlds. All counts are numbers of key frames.

Two per-frame events, with thresholds in ``ExposureConfig`` (defaults are the issue-28 numbers):

* the expert brakes: v0 - min future v > ``expert_brake_mps`` (1.0 m/s), with v0 the context's
  ``speed`` and min future v its ``min_future_speed`` (the 10 Hz minimum over the 3 s future);
* the ego is already braking: its ego-status longitudinal acceleration (``ego_status[:, 3]``,
  m/s^2, the "CAN bus" a planner reads) is <= ``ego_brake_mps2`` (-0.5 m/s^2).

An *onset* frame is one where the expert brakes while the ego is not yet braking: the only
frames where a planner can learn that a cause (and not the ego's own past) makes it brake.

Rows per cause (the frame context flags: ``jaywalk``, ``lead_braking``, ``cut_in``,
``crossing_traffic``, ``crossing_pedestrian``; see ``world.frames``) and per map-borne
correlate *without* its cause:

  <name>_frames: frames where it is present
  <name>_brakes: of those, frames where the expert brakes (the cause's *exposure*: frames where it
    acts on the expert; for a correlate: braking that something else explains)
  <name>_onsets: of those, frames where the ego is not yet braking
  <cause>_brakes_alone (causes only): frames where the expert brakes with it and no other cause is
    present (a jaywalker is a crossing pedestrian: those two count as one cause here); the
    default world's causes meet at junctions, where each one's ``_brakes`` also counts braking
    for the others

Correlates without a cause: ``crosswalk_no_ped`` (crosswalk paint in range, nobody crossing the
route), ``junction_no_event`` (junction in range, no braking lead and no crossing traffic),
``barriers_no_cones`` (barriers in range, no cones), ``no_agent_cause`` (none of the five causes).

The states the causal pairs ask about, observationally (rows when the split's boxes are read):
a *calm* ego (not yet braking) with ``calm_lead_closing`` a vehicle ahead in its lane (|x| <
``lane_half_m``, 0 < y <= ``ahead_m``) that it closes on faster than ``closing_mps`` (its speed
minus the vehicle's forward velocity), or ``calm_ped_in_path`` a pedestrian ahead within
``path_half_m`` of its path (same range); ``_frames`` and ``_brakes`` as above. Onset scenes
(``world.onset``): ``onset_scene_frames`` (frames of onset scenes), ``onset_key_frames`` (their
key frames: the cause has run ``onset_lead_s``, the ego's past is the event-free one), with
``onset_key_brakes``, ``onset_key_calm`` (the ego not yet braking) and ``onset_key_correlate``
(the key frames whose onset came with its map correlate).

Totals: ``expert_brakes`` (frames), ``ego_braking`` (frames), ``onsets`` (frames),
``onsets_with_agent_cause`` (frames), ``p_ego_braking_given_expert_brakes``,
``p_expert_brakes_given_ego_braking``, ``p_expert_brakes_given_ego_not_braking`` (shares; None
with nothing to condition on).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.config import ConfigError
from causalvad.world.agents import CLASS

CAUSES = ("jaywalk", "lead_braking", "cut_in", "crossing_traffic", "crossing_pedestrian")
CORRELATES = ("crosswalk_no_ped", "junction_no_event", "barriers_no_cones", "no_agent_cause")
EGO_ACCEL_COLUMN = 3  # ego_status: vx, vy, ax, ay, yaw rate; y is forward, so ay is longitudinal


@dataclass
class ExposureConfig:
    """Thresholds of the braking events (m/s, m/s^2); see the module docstring."""

    expert_brake_mps: float = 1.0  # the expert brakes: v0 - min future v > this
    ego_brake_mps2: float = -0.5  # the ego already brakes: longitudinal acceleration <= this
    closing_mps: float = 2.0  # calm_lead_closing: the ego closes on the vehicle faster than this
    ahead_m: float = 30.0  # the onset states look this far ahead
    lane_half_m: float = 1.75  # half the ego lane (a vehicle in it)
    path_half_m: float = 2.0  # half the ego's path (a pedestrian in it)

    def validate(self) -> "ExposureConfig":
        """Raise ConfigError naming the field when a value is out of its range."""
        for name in ("expert_brake_mps", "ego_brake_mps2", "closing_mps", "ahead_m", "lane_half_m", "path_half_m"):
            if not isinstance(getattr(self, name), (int, float)) or isinstance(getattr(self, name), bool):
                raise ConfigError(f"exposure config field {name!r} is {getattr(self, name)!r}; expected a number")
        if self.expert_brake_mps <= 0:
            raise ConfigError(f"exposure config field 'expert_brake_mps' is {self.expert_brake_mps}; expected > 0 (m/s)")
        for name in ("ahead_m", "lane_half_m", "path_half_m"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"exposure config field {name!r} is {getattr(self, name)}; expected > 0 (m)")
        if self.ego_brake_mps2 > 0:
            raise ConfigError(f"exposure config field 'ego_brake_mps2' is {self.ego_brake_mps2}; expected <= 0 (m/s^2, a deceleration)")
        return self


TOTAL_ROWS = (
    ("expert_brakes", "{:.0f}"), ("ego_braking", "{:.0f}"), ("onsets", "{:.0f}"), ("onsets_with_agent_cause", "{:.0f}"),
    ("p_ego_braking_given_expert_brakes", "{:.3f}"), ("p_expert_brakes_given_ego_braking", "{:.3f}"),
    ("p_expert_brakes_given_ego_not_braking", "{:.3f}"),
)
ONSET_STATE_ROWS = tuple((f"{name}_{what}", "{:.0f}") for name in ("calm_lead_closing", "calm_ped_in_path") for what in ("frames", "brakes"))
ONSET_SCENE_ROWS = tuple((name, "{:.0f}") for name in ("onset_scene_frames", "onset_key_frames", "onset_key_brakes", "onset_key_calm",
                                                      "onset_key_correlate"))
EXPOSURE_ROWS = TOTAL_ROWS + ONSET_STATE_ROWS + ONSET_SCENE_ROWS + tuple((f"{name}_{what}", "{:.0f}") for name in CAUSES + CORRELATES
                                   for what in ("frames", "brakes", "onsets") + (("brakes_alone",) if name in CAUSES else ()))
PEDESTRIAN_CAUSES = ("jaywalk", "crossing_pedestrian")  # a jaywalker is a crossing pedestrian


def braking_events(context: list[dict], ego_status: np.ndarray, cfg: ExposureConfig | None = None):
    """(expert brakes (N,) bool, ego already braking (N,) bool) of N frames."""
    cfg = (cfg or ExposureConfig()).validate()
    ego_status = np.asarray(ego_status, dtype=np.float64)
    if ego_status.shape != (len(context), 5):
        raise ValueError(f"ego_status has shape {ego_status.shape}; expected ({len(context)}, 5) for {len(context)} frames")
    drop = np.array([float(c.get("speed", 0.0)) - float(c.get("min_future_speed", c.get("speed", 0.0))) for c in context])
    expert = drop > cfg.expert_brake_mps
    ego = ego_status[:, EGO_ACCEL_COLUMN] <= cfg.ego_brake_mps2
    return expert, ego


def presence(context: list[dict]) -> dict:
    """{cause or correlate: (N,) bool}: where each is present (see the module docstring)."""

    def flag(key):
        return np.array([bool(c.get(key, False)) for c in context], dtype=bool)

    out = {name: flag(name) for name in CAUSES}
    any_cause = np.logical_or.reduce([out[name] for name in CAUSES]) if context else np.zeros(0, bool)
    out["crosswalk_no_ped"] = flag("crosswalk") & ~out["crossing_pedestrian"]
    out["junction_no_event"] = flag("intersection") & ~(out["lead_braking"] | out["crossing_traffic"])
    out["barriers_no_cones"] = flag("barriers") & ~flag("cones")
    out["no_agent_cause"] = ~any_cause
    return out


VEHICLES = np.array([CLASS[name] for name in ("car", "truck", "construction_vehicle", "bus", "trailer", "motorcycle", "bicycle")])


def onset_states(data: dict, cfg: ExposureConfig) -> dict:
    """{"calm_lead_closing": (N,) bool, "calm_ped_in_path": (N,) bool} from ``data``'s flat
    ``boxes`` (B, 7), ``velocities`` (B, 2), ``labels`` (B,) and per-frame ``n_boxes`` (N,),
    ego frame (x right, y forward, m and m/s), and its ``ego_status`` (N, 5), before the calm test."""
    n = np.asarray(data["n_boxes"], dtype=np.int64)
    frame = np.repeat(np.arange(len(n)), n)
    boxes, velocities, labels = np.asarray(data["boxes"]), np.asarray(data["velocities"]), np.asarray(data["labels"])
    x, y = boxes[:, 0], boxes[:, 1]
    ahead = (y > 0) & (y <= cfg.ahead_m)
    ego_speed = np.asarray(data["ego_status"], dtype=np.float64)[frame, 1]
    closing = np.isin(labels, VEHICLES) & ahead & (np.abs(x) < cfg.lane_half_m) & (ego_speed - velocities[:, 1] > cfg.closing_mps)
    in_path = (labels == CLASS["pedestrian"]) & ahead & (np.abs(x) < cfg.path_half_m)
    return {"calm_lead_closing": np.bincount(frame[closing], minlength=len(n)) > 0,
            "calm_ped_in_path": np.bincount(frame[in_path], minlength=len(n)) > 0}


def exposure_stats(data: dict, cfg: ExposureConfig | None = None) -> dict:
    """Counts and shares of one split (keys of ``EXPOSURE_ROWS``) from ``data``'s ``context``
    (list of N dicts) and ``ego_status`` (N, 5); the onset-state rows when it also holds the
    boxes (``onset_states``)."""
    cfg = (cfg or ExposureConfig()).validate()
    context = data["context"]
    expert, ego = braking_events(context, data["ego_status"], cfg)
    onset = expert & ~ego
    present = presence(context)

    def share(values, given):
        return float(values[given].mean()) if given.any() else None

    out = {
        "expert_brakes": int(expert.sum()), "ego_braking": int(ego.sum()), "onsets": int(onset.sum()),
        "onsets_with_agent_cause": int((onset & ~present["no_agent_cause"]).sum()),
        "p_ego_braking_given_expert_brakes": share(ego, expert),
        "p_expert_brakes_given_ego_braking": share(expert, ego),
        "p_expert_brakes_given_ego_not_braking": share(expert, ~ego),
    }
    if "n_boxes" in data:
        for name, where in onset_states(data, cfg).items():
            out[f"{name}_frames"] = int((where & ~ego).sum())
            out[f"{name}_brakes"] = int((where & ~ego & expert).sum())
    scene = np.array(["onset" in c for c in context], dtype=bool)
    key = np.array([c.get("onset_key_frame", -1) == c.get("frame_index") for c in context], dtype=bool) & scene
    out.update(onset_scene_frames=int(scene.sum()), onset_key_frames=int(key.sum()), onset_key_brakes=int((key & expert).sum()),
               onset_key_calm=int((key & ~ego).sum()),
               onset_key_correlate=int((key & np.array([bool(c.get("onset_correlate", False)) for c in context], dtype=bool)).sum()))
    for name, where in present.items():
        out[f"{name}_frames"] = int(where.sum())
        out[f"{name}_brakes"] = int((where & expert).sum())
        out[f"{name}_onsets"] = int((where & onset).sum())
        if name in CAUSES:
            same = PEDESTRIAN_CAUSES if name in PEDESTRIAN_CAUSES else (name,)
            others = [present[o] for o in CAUSES if o not in same]
            out[f"{name}_brakes_alone"] = int((where & expert & ~np.logical_or.reduce(others)).sum())
    return out
