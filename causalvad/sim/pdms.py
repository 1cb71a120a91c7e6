"""NAVSIM's PDM score of one simulated ego rollout (pure functions on arrays).

    PDMS = NC x DAC x (5 TTC + 5 EP + 2 C) / 12

computed on a rollout of T+1 states at ``dt`` (NAVSIM: 4 s at 10 Hz, 41 states) in which the
agents replay their logged tracks (non-reactive). The formula and the sub-scores below are
NAVSIM's ``PDMScorer`` (v1, the PDMS the paper reports; driving-direction compliance has weight
0 and is left out); what is fed to them follows the ``PdmsRules`` given (``sim.profile``:
``navsim-v1`` by default, the comfort's lateral acceleration 0 as NAVSIM's simulated states
carry it, the stopped-track speed read at the rollout's first frame; the ego box VAD's or
NAVSIM's). Where the world differs from NAVSIM's inputs (the plan horizon, the junction's
lanes, the controller) is listed in docs/closed_loop_rules.md.

NC, no at-fault collisions, in {0, 0.5, 1}: at each step every agent touching the ego box is
  classified (``collisions.collision_type``; the agent's speed read at the rollout's first
  frame, as NAVSIM's ``unique_objects`` keep it, or with ``stopped_track_speed="contact"`` at the
  contact step); an at-fault contact scores 0 with an agent and 0.5
  with a static object (barrier, cone); NC is the minimum over contacts. A contact that is not
  at fault puts that agent on an ignore list for the later steps (of NC, not of TTC).
DAC, drivable-area compliance, in {0, 1}: 0 when at some step a box corner leaves the drivable
  area.
TTC, time to collision within bound, in {0, 1}: at each step where the ego moves (speed >=
  5e-3 m/s), the ego box is pushed forward along its heading at its current speed by 0, 0.3, 0.6
  and 0.9 s and checked against the agents at those future times; a hit scores 0 when the agent
  is ahead (within 30 deg of the heading) or, with the ego in multiple lanes, off the road or in
  the junction box, when it is not behind (> 150 deg); any other hit ignores that agent from then
  on. The agents' logged tracks must reach 9 steps past the rollout (held still where they end).
EP, ego progress, in [0, 1]: the progress of the box centre along the route (projected end minus
  projected start, clipped at 0), times the product NC x DAC, divided by the largest such value
  among the planner and the reference planner (the world's expert, NAVSIM's PDM-Closed); when
  that largest value is at most 5 m, EP = 1 (0 if the planner's NC x DAC is 0).
C, comfort, in {0, 1}: nuPlan's bounds on Savitzky-Golay estimates over the rollout, all strict:
  longitudinal acceleration in (-4.05, 2.40) m/s^2, |lateral acceleration| < 4.89 m/s^2,
  |jerk magnitude| < 8.37 m/s^3, |longitudinal jerk| < 4.13 m/s^3, |yaw rate| < 0.95 rad/s,
  |yaw acceleration| < 1.93 rad/s^2 (filter windows as NAVSIM: accelerations over the whole
  rollout, poly 2; jerks differentiate an 8-sample poly-2 smoothing over the whole rollout; yaw
  rate a 5-sample poly-2 first derivative, yaw acceleration a 5-sample poly-3 second derivative).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.signal import savgol_filter

from causalvad.geometry import box_corners
from causalvad.sim.collisions import at_fault, collision_type, contacts, ego_centre, ego_corners, is_ahead, is_behind, object_kind
from causalvad.sim.profile import PdmsRules, pdms_rules
from causalvad.sim.roadmap import RoadGeometry
from causalvad.world.paths import Path

WEIGHTS = {"ttc": 5.0, "ep": 5.0, "comfort": 2.0}
TTC_OFFSETS = (0, 3, 6, 9)  # steps of 0.1 s: 0, 0.3, 0.6, 0.9 s
TTC_STOPPED_SPEED = 5e-3  # m/s
PROGRESS_THRESHOLD = 5.0  # m
COMFORT_BOUNDS = {
    "lon_accel": (-4.05, 2.40), "lat_accel": (-4.89, 4.89), "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13), "yaw_rate": (-0.95, 0.95), "yaw_accel": (-1.93, 1.93),
}


@dataclass
class Rollout:
    """An ego rollout of T+1 states ``dt`` s apart: xy (T+1,2) origin (m, global), yaw (T+1,) rad,
    speed (T+1,) m/s, lon_accel (T+1,) and lat_accel (T+1,) m/s^2 (ego frame)."""

    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    lon_accel: np.ndarray
    lat_accel: np.ndarray
    dt: float = 0.1

    def check(self, where: str = "rollout") -> "Rollout":
        n = len(self.xy)
        for name in ("xy", "yaw", "speed", "lon_accel", "lat_accel"):
            value = np.asarray(getattr(self, name), float)
            want = (n, 2) if name == "xy" else (n,)
            if value.shape != want:
                raise ValueError(f"{where}: field {name!r} has shape {value.shape}, expected {want}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{where}: field {name!r} holds NaN or inf")
        if n < 2:
            raise ValueError(f"{where}: {n} states; a rollout needs at least 2")
        return self


@dataclass
class Agents:
    """Logged agents over at least the rollout's steps: xy (A,S,2) box centres m, yaw (A,S) rad,
    speed (A,S) m/s, size (A,3) w, l, h, labels (A,) int."""

    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    size: np.ndarray
    labels: np.ndarray

    def padded(self, steps: int) -> "Agents":
        """The first ``steps`` steps; an agent whose track ends sooner holds its last state."""
        have = self.xy.shape[1]
        if have >= steps:
            return Agents(self.xy[:, :steps], self.yaw[:, :steps], self.speed[:, :steps], self.size, self.labels)
        idx = np.minimum(np.arange(steps), have - 1)
        return Agents(self.xy[:, idx], self.yaw[:, idx], self.speed[:, idx], self.size, self.labels)


def no_at_fault_collisions(roll: Rollout, agents: Agents, areas: dict, rules: PdmsRules | None = None
                           ) -> tuple[float, float | None, list]:
    """-> (NC, time of the first at-fault contact in s or None, contact records)."""
    rules = pdms_rules(rules)
    n = len(roll.xy)
    ag = agents.padded(n)
    ignored: set[int] = set()
    score, first, records = 1.0, None, []
    for t, a in contacts(roll.xy, roll.yaw, ag.xy, ag.yaw, ag.size, rules.box):
        if a in ignored:
            continue
        speed = ag.speed[a, 0] if rules.stopped_track_speed == "first_frame" else ag.speed[a, t]
        kind = collision_type(roll.xy[t], roll.yaw[t], roll.speed[t], ag.xy[a, t], ag.yaw[a, t], ag.size[a],
                              speed, ag.labels[a], rules.box)
        fault = at_fault(kind, areas["multiple_lanes"][t] or areas["non_drivable"][t])
        records.append({"step": int(t), "agent": int(a), "type": kind, "at_fault": bool(fault), "object": object_kind(ag.labels[a])})
        if fault:
            score = min(score, 0.5 if object_kind(ag.labels[a]) == "static" else 0.0)
            first = t * roll.dt if first is None else first
        else:
            ignored.add(a)
    return score, first, records


def drivable_area_compliance(areas: dict) -> float:
    return 0.0 if areas["non_drivable"].any() else 1.0


def time_to_collision(roll: Rollout, agents: Agents, areas: dict, box: tuple | None = None) -> tuple[float, float | None]:
    """-> (TTC score, time of the first violation in s or None). ``box``: the ego box
    (length, width, centre ahead; default VAD's)."""
    n = len(roll.xy)
    ag = agents.padded(n + max(TTC_OFFSETS))
    if len(ag.labels) == 0:
        return 1.0, None
    corners = ego_corners(roll.xy, roll.yaw, box)  # (n,4,2)
    heading = np.stack([np.cos(roll.yaw), np.sin(roll.yaw)], axis=-1)
    ignored: set[int] = set()
    reach = np.hypot(ag.size[:, 0], ag.size[:, 1]) / 2 + 3.0
    # Candidates of every (step, offset) at once: agents whose centre is within ``reach`` of the
    # pushed ego box's centre (a conservative pre-filter: reach exceeds both half diagonals).
    offsets = np.asarray(TTC_OFFSETS)
    shifts = heading[:, None, :] * (roll.speed[:, None] * offsets[None, :] * roll.dt)[..., None]  # (n,O,2)
    centres = corners.mean(axis=1)[:, None, :] + shifts
    steps = np.arange(n)[:, None] + offsets[None, :]  # (n,O)
    close = np.linalg.norm(ag.xy[:, steps] - centres[None], axis=-1) < reach[:, None, None]  # (A,n,O)
    for t in np.flatnonzero((roll.speed >= TTC_STOPPED_SPEED) & close.any(axis=(0, 2))).tolist():
        for o, off in enumerate(TTC_OFFSETS):
            near = np.flatnonzero(close[:, t, o])
            if len(near) == 0:
                continue
            box = corners[t] + heading[t] * roll.speed[t] * off * roll.dt
            polys = shapely.polygons(box_corners(ag.xy[near, t + off], ag.yaw[near, t + off], ag.size[near, 0], ag.size[near, 1]))
            hits = near[shapely.intersects(shapely.Polygon(box), polys)]
            for a in hits.tolist():
                if a in ignored:
                    continue
                special = areas["multiple_lanes"][t] or areas["non_drivable"][t] or areas["in_intersection"][t]
                centre = ag.xy[a, t + off]
                if is_ahead(roll.xy[t], roll.yaw[t], centre) or (special and not is_behind(roll.xy[t], roll.yaw[t], centre)):
                    return 0.0, t * roll.dt
                ignored.add(a)
    return 1.0, None


def route_progress(roll: Rollout, route: Path, box: tuple | None = None) -> float:
    """Progress (m, >= 0) of the box centre along ``route`` from the first to the last state."""
    centre = ego_centre(roll.xy[[0, -1]], roll.yaw[[0, -1]], box)
    s, _ = route.project(centre)
    return float(max(0.0, s[1] - s[0]))


def ego_progress(raw: float, multiplier: float, reference_raw: float, reference_multiplier: float = 1.0) -> float:
    """NAVSIM's normalisation of the progress (m) against the reference planner's."""
    mine, ref = raw * multiplier, reference_raw * reference_multiplier
    best = max(mine, ref)
    if best > PROGRESS_THRESHOLD:
        return float(mine / best)
    return 0.0 if multiplier == 0.0 else 1.0


def comfort(roll: Rollout) -> tuple[float, dict]:
    """-> (C, {bound name: within bounds}) (see the module doc for the filters)."""
    n, dt = len(roll.xy), roll.dt

    def smooth(x, window, poly=2):
        window = min(window, n)
        return np.round(savgol_filter(x, window_length=window, polyorder=min(poly, window - 1), axis=-1), 8)

    def derive(x, window, poly=2, order=1):
        window = min(window, n)
        return savgol_filter(x, window_length=window, polyorder=min(poly, window - 1), deriv=order, delta=dt, axis=-1)

    lon = np.asarray(roll.lon_accel, float)
    lat = np.asarray(roll.lat_accel, float)
    heading = np.unwrap(np.asarray(roll.yaw, float))
    values = {
        "lon_accel": smooth(lon, n),
        "lat_accel": smooth(lat, n),
        "jerk": np.round(derive(smooth(np.hypot(lon, lat), 8), n), 8),
        "lon_jerk": np.round(derive(smooth(lon, 8), n), 8),
        "yaw_rate": np.round(derive(heading, 5), 8),
        "yaw_accel": np.round(derive(heading, 5, poly=3, order=2), 8),
    }
    ok = {k: bool(np.all((v > COMFORT_BOUNDS[k][0]) & (v < COMFORT_BOUNDS[k][1]))) for k, v in values.items()}
    return float(all(ok.values())), ok


def multiplier_of(roll: Rollout, agents: Agents, road: RoadGeometry, rules: PdmsRules | None = None) -> float:
    """NC x DAC of a rollout (what EP's normalisation weighs the reference's progress by)."""
    rules = pdms_rules(rules)
    areas = road.ego_areas(ego_corners(roll.xy, roll.yaw, rules.box), roll.xy)
    return no_at_fault_collisions(roll, agents, areas, rules)[0] * drivable_area_compliance(areas)


def pdm_score(roll: Rollout, agents: Agents, road: RoadGeometry, route: Path, reference: Rollout,
              rules: PdmsRules | str | None = None) -> dict:
    """Every sub-score and the PDMS of ``roll`` against the reference rollout (same start), the
    inputs read as ``rules`` says (default ``navsim-v1``; the rollouts' ``lat_accel`` is the
    caller's: ``pdms_frames.rollout_of``)."""
    rules = pdms_rules(rules)
    roll.check("pdm_score rollout")
    reference.check("pdm_score reference rollout")
    areas = road.ego_areas(ego_corners(roll.xy, roll.yaw, rules.box), roll.xy)
    nc, nc_time, records = no_at_fault_collisions(roll, agents, areas, rules)
    dac = drivable_area_compliance(areas)
    ttc, ttc_time = time_to_collision(roll, agents, areas, rules.box)
    raw = route_progress(roll, route, rules.box)
    ref_raw = route_progress(reference, route, rules.box)
    ep = ego_progress(raw, nc * dac, ref_raw, multiplier_of(reference, agents, road, rules))
    c, comfort_ok = comfort(roll)
    weighted = (WEIGHTS["ttc"] * ttc + WEIGHTS["ep"] * ep + WEIGHTS["comfort"] * c) / sum(WEIGHTS.values())
    return {"pdms": float(nc * dac * weighted), "nc": nc, "dac": dac, "ttc": ttc, "ep": ep, "comfort": c,
            "progress_m": raw, "reference_progress_m": ref_raw, "collision_time_s": nc_time, "ttc_time_s": ttc_time,
            "comfort_bounds": comfort_ok, "contacts": records}


def aggregate_pdms(frames: list[dict]) -> dict:
    """Means over scored frames of PDMS and every sub-score (NAVSIM averages per frame)."""
    if not frames:
        return {"num_frames": 0}
    keys = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
    return {"num_frames": len(frames), **{k: float(np.mean([f[k] for f in frames])) for k in keys}}
