"""Metric profiles: which rules score a closed-loop drive (plain dataclasses with presets).

A drive is scored by two rule sets, each named and recorded in DRIVE.json (``profile``):

``DrivingRules`` -- what ends a route and what DS / RC / SR count (``infractions``,
``driving_score``, ``routes``). Presets:

  bench2drive (default)  Bench2Drive's leaderboard rules, as far as the world has them:
      * time limit: 300 s plus, for every metre of route progress, 1 / (10 % of the speed
        limit) s (``timer.RouteTimeoutBehavior``); the *speed limit* of a route is its cruise
        speed, the free speed the world's road sets for the expert (8..13.5 m/s); the route
        ends unpenalised (``route_timeout``). The scene is simulated ``log_slack_s`` (65 s)
        past the expert's arrival and a route also ends unpenalised where that log ends
        (``log_end``); at world speeds the 300 s clock never binds first.
      * blocked: speed below 0.1 m/s for more than 60 s ends the route, no penalty
        (``ActorBlockedTest``, ``vehicle_blocked``).
      * collisions: every contact while the ego moves at >= 0.1 m/s, whoever is at fault; a
        contact is dropped as a repeat when it is with the agent of the last counted one
        within 5 s of it, or while the ego is still within 5 m of where that one happened
        (``CollisionTest``); penalties 0.5 / 0.6 / 0.65 (pedestrian / vehicle / static).
      * outside the route lanes: the ego's box centre more than a lane half width + 0.5 m
        from every lane (here: more than 0.5 m outside the drivable area), or in a lane whose
        direction is more than 120 deg from its heading (wrong direction; not in the junction
        box) (``OutsideRouteLanesTest``). RC keeps that progress; the penalty is multiplied
        by (1 - share of the route's length progressed outside).
      * route deviation: the ego origin more than 30 m from the route ends it, no penalty
        (``InRouteTest``).
  legacy  the rules DRIVE.json files were scored by before profiles existed: time limit at
      the expert's arrival + 5 s; 10 s below 0.1 m/s ends the route with the 0.7
      "scenario timeout" penalty; collisions only at fault (NAVSIM's rule), once per agent;
      off-road when a box corner leaves the drivable area, that progress left out of RC and
      unpenalised; no wrong-direction check; deviation at 10 m.

``PdmsRules`` -- the inputs of NAVSIM's PDMS on the key frames (``pdms``, ``pdms_frames``).
Presets:

  navsim-v1 (default)  NAVSIM v1: lateral acceleration 0 in the comfort input (NAVSIM's
      simulated states carry none); the stopped-track test reads an agent's speed at the
      rollout's first frame; the world's ego box (VAD's 4.084 x 1.85 m).
  navsim-v1-box  navsim-v1 with NAVSIM's ego box (5.176 x 2.297 m, centre 1.461 m ahead of
      the rear axle: nuPlan's Pacifica).
  legacy  lateral acceleration v * yaw rate, the stopped-track speed at the contact step,
      VAD's box.

Every planner of the package plans 3 s (the sample contract's 6 steps); the 4th second of the
4 s rollout is the continuation of the plan's last segment (``controller.track``), under every
preset (``PDMS_HORIZON``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from causalvad.errors import ConfigError

PDMS_HORIZON = "3 s plan, then its last segment continued to 4 s"


@dataclass(frozen=True)
class DrivingRules:
    """The DS / RC / SR rules (see the module doc). Times in s, distances in m, speeds in m/s."""

    name: str = "bench2drive"
    time_limit: str = "bench2drive"  # "bench2drive" (300 s + progress clock) | "expert_arrival" (+ time_slack_s)
    log_slack_s: float = 65.0  # scene simulated past the expert's arrival; the route ends there at the latest
    min_timeout_s: float = 300.0
    timeout_speed_share: float = 0.10  # of the speed limit (the route's cruise speed)
    blocked_s: float = 60.0
    blocked_speed: float = 0.1
    blocked_penalised: bool = False  # True: the end is a "scenario_timeout" infraction (0.7)
    collisions: str = "every_contact"  # "every_contact" | "at_fault_once"
    contact_min_speed: float = 0.1  # every_contact: slower contacts are not counted
    repeat_s: float = 5.0  # every_contact: the last counted agent is remembered this long
    repeat_m: float = 5.0  # every_contact: ... and its place until the ego is this far from it
    off_road: str = "lane_centre"  # "lane_centre" (centre beyond the margin, a penalty) | "box_corner" (out of RC)
    off_road_margin_m: float = 0.5
    wrong_direction: bool = True
    wrong_direction_deg: float = 120.0
    deviation_m: float = 30.0

    def validate(self) -> "DrivingRules":
        _choice(self, "time_limit", ("bench2drive", "expert_arrival"))
        _choice(self, "collisions", ("every_contact", "at_fault_once"))
        _choice(self, "off_road", ("lane_centre", "box_corner"))
        for name in ("log_slack_s", "min_timeout_s", "timeout_speed_share", "blocked_s", "deviation_m"):
            _positive(self, name)
        for name in ("blocked_speed", "contact_min_speed", "repeat_s", "repeat_m", "off_road_margin_m"):
            _non_negative(self, name)
        if not 0.0 < self.wrong_direction_deg <= 180.0:
            raise ConfigError(f"driving rules {self.name!r}: wrong_direction_deg={self.wrong_direction_deg}; expected (0, 180]")
        return self


@dataclass(frozen=True)
class PdmsRules:
    """The PDMS inputs (see the module doc)."""

    name: str = "navsim-v1"
    lat_accel: str = "zero"  # "zero" (NAVSIM's simulated states) | "v_omega" (speed x yaw rate)
    stopped_track_speed: str = "first_frame"  # "first_frame" | "contact"
    ego_box: str = "vad"  # "vad" (4.084 x 1.85 m) | "navsim" (5.176 x 2.297 m)

    def validate(self) -> "PdmsRules":
        _choice(self, "lat_accel", ("zero", "v_omega"))
        _choice(self, "stopped_track_speed", ("first_frame", "contact"))
        _choice(self, "ego_box", tuple(EGO_BOXES))
        return self

    @property
    def box(self) -> tuple[float, float, float]:
        """(length, width, centre ahead of the origin) in m."""
        return EGO_BOXES[self.ego_box]


# (length, width, box centre ahead of the ego origin / rear axle), m.
EGO_BOXES = {"vad": (4.084, 1.85, 0.5), "navsim": (5.176, 2.297, 1.461)}

DRIVING_PRESETS = {
    "bench2drive": DrivingRules(),
    "legacy": DrivingRules(name="legacy", time_limit="expert_arrival", log_slack_s=5.0, blocked_s=10.0,
                           blocked_penalised=True, collisions="at_fault_once", off_road="box_corner",
                           wrong_direction=False, deviation_m=10.0),
}
PDMS_PRESETS = {
    "navsim-v1": PdmsRules(),
    "navsim-v1-box": PdmsRules(name="navsim-v1-box", ego_box="navsim"),
    "legacy": PdmsRules(name="legacy", lat_accel="v_omega", stopped_track_speed="contact"),
}
DEFAULT_DRIVING = "bench2drive"
DEFAULT_PDMS = "navsim-v1"


def driving_rules(name: str | DrivingRules | None = None) -> DrivingRules:
    """The preset ``name`` (default ``bench2drive``), or a ``DrivingRules`` validated as given."""
    if isinstance(name, DrivingRules):
        return name.validate()
    name = DEFAULT_DRIVING if name is None else str(name)
    if name not in DRIVING_PRESETS:
        raise ConfigError(f"unknown driving profile {name!r}; presets: {', '.join(DRIVING_PRESETS)}")
    return DRIVING_PRESETS[name].validate()


def pdms_rules(name: str | PdmsRules | None = None) -> PdmsRules:
    """The preset ``name`` (default ``navsim-v1``), or a ``PdmsRules`` validated as given."""
    if isinstance(name, PdmsRules):
        return name.validate()
    name = DEFAULT_PDMS if name is None else str(name)
    if name not in PDMS_PRESETS:
        raise ConfigError(f"unknown PDMS profile {name!r}; presets: {', '.join(PDMS_PRESETS)}")
    return PDMS_PRESETS[name].validate()


def profile_record(driving: DrivingRules, pdms: PdmsRules) -> dict:
    """What DRIVE.json records under ``profile``: both rule sets, every field, and the horizon."""
    return {"driving": dataclasses.asdict(driving), "pdms": {**dataclasses.asdict(pdms), "horizon": PDMS_HORIZON}}


def profile_names(result: dict) -> tuple[str, str]:
    """(driving, PDMS) profile names of a DRIVE.json; a file written before profiles is legacy."""
    prof = result.get("profile")
    if not prof:
        return "legacy", "legacy"
    return prof["driving"]["name"], prof["pdms"]["name"]


def _choice(cfg, name: str, allowed: tuple) -> None:
    value = getattr(cfg, name)
    if value not in allowed:
        raise ConfigError(f"{type(cfg).__name__} {cfg.name!r}: {name}={value!r}; expected one of {', '.join(allowed)}")


def _positive(cfg, name: str) -> None:
    value = getattr(cfg, name)
    if not value > 0:
        raise ConfigError(f"{type(cfg).__name__} {cfg.name!r}: {name}={value!r}; expected > 0")


def _non_negative(cfg, name: str) -> None:
    value = getattr(cfg, name)
    if not value >= 0:
        raise ConfigError(f"{type(cfg).__name__} {cfg.name!r}: {name}={value!r}; expected >= 0")
