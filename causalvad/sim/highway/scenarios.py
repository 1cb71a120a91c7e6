"""The highway-env environments we drive, their route and goal, and a seeded reset.

Every environment runs at 10 Hz (``simulation_frequency`` = ``policy_frequency`` = 10: one
highway-env step is one 0.1 s step of our controller, the world's rate; we re-plan every 5th
step, at 2 Hz). Otherwise each keeps highway-env's defaults, except where named below:

  intersection-v1  4-way junction, the ego turns left to ``o1`` (its default destination), gives
                   way to the priority road; goal: 25 m into the exit lane (its ``has_arrived``);
                   ``spawn_probability`` 0.06 per 0.1 s step = its default 0.6 per 1 s step.
  roundabout-v0    enter, give way, leave at ``nxs`` (its default route); goal: the end of the
                   exit lane ``nx -> nxs`` (92 m); ``duration`` 20 s instead of 11 s, in which
                   its own IDM ego at its start speed (8 m/s) cannot arrive.
  merge-v0         highway with a merging ramp (cut-ins); goal: x = 370 m, where the env ends
                   the episode; it never truncates, so our time limit is ``MERGE_LIMIT_S``.
  highway-v0       4 lanes, 50 cars (car following, lead braking, lane keeping); no destination,
                   so the goal is ``HIGHWAY_GOAL_M`` down the road.

The route is the chain of lanes highway-env's own route planner follows (``plan_route_to`` /
``RoadNetwork.next_lane``), as a ``world.paths.Path`` in our global frame G (``frames``),
extended ``TAIL_M`` past the goal so that an ego beyond it still projects. Time limit: the
env's ``duration`` (its truncation).

highway-env's intersection sets class attributes of ``IDMVehicle`` (jam distance, comfort
accelerations) at every reset and never restores them; ``reset_env`` restores them first, so
an episode does not depend on which environment ran before it in the process.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from causalvad.sim.highway import import_highway_env
from causalvad.sim.highway.frames import LINE_SPACING_M, hw_to_global
from causalvad.world.paths import Path

SIM_HZ = 10
MERGE_LIMIT_S = 30.0
ROUNDABOUT_LIMIT_S = 20.0
HIGHWAY_GOAL_M = 500.0
TAIL_M = 30.0
ABILITIES = ("merging", "give_way", "turning", "car_following")


@dataclass(frozen=True)
class Scenario:
    env_id: str
    config: dict = field(default_factory=dict)   # overrides of the env's default_config
    destination: str | None = None               # node of the road network the route leads to
    goal: str = "end"                            # "end" of the route, "exit:<m>" into the last lane, "x:<m>", "ahead:<m>"
    time_limit_s: float | None = None            # None: the env's duration
    abilities: tuple = ()


SCENARIOS = {
    "intersection-v1": Scenario("intersection-v1", {"spawn_probability": 0.06}, "o1", "exit:25", None, ("give_way", "turning")),
    "roundabout-v0": Scenario("roundabout-v0", {"duration": ROUNDABOUT_LIMIT_S}, "nxs", "end", None, ("give_way", "turning")),
    "merge-v0": Scenario("merge-v0", {}, "d", "x:370", MERGE_LIMIT_S, ("merging",)),
    "highway-v0": Scenario("highway-v0", {}, None, f"ahead:{HIGHWAY_GOAL_M:g}", None, ("car_following",)),
}


def scenario(env_id: str) -> Scenario:
    if env_id not in SCENARIOS:
        raise ValueError(f"--sim highway:{env_id}: unknown environment; expected one of {', '.join(SCENARIOS)}")
    return SCENARIOS[env_id]


_IDM_DEFAULTS: dict = {}


def make_env(env_id: str):
    """The unwrapped highway-env environment of ``env_id`` at 10 Hz (not reset yet)."""
    import gymnasium as gym  # heavy: gymnasium

    import_highway_env()
    from highway_env.vehicle.behavior import IDMVehicle  # optional: highway-env, the [highway] extra

    if not _IDM_DEFAULTS:
        _IDM_DEFAULTS.update({k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")})
    sc = scenario(env_id)
    config = {"simulation_frequency": SIM_HZ, "policy_frequency": SIM_HZ, **sc.config}
    with warnings.catch_warnings():
        # gymnasium warns that intersection-v1 / roundabout-v0 / merge-v0 have newer versions (the
        # ConnectedLane variants of highway-env 1.12); these are the ids the issue names.
        warnings.filterwarnings("ignore", message=".*is out of date.*")
        env = gym.make(env_id, config=config).unwrapped
    return env


def reset_env(env, seed: int):
    """A seeded reset with ``IDMVehicle``'s class attributes restored first (see the module doc)."""
    from highway_env.vehicle.behavior import IDMVehicle  # optional: highway-env, the [highway] extra

    for k, v in _IDM_DEFAULTS.items():
        setattr(IDMVehicle, k, v)
    env.reset(seed=int(seed))
    return env


def time_limit_s(env, sc: Scenario) -> float:
    return float(sc.time_limit_s if sc.time_limit_s is not None else env.config["duration"])


@dataclass
class HighwayRoute:
    """The ego's route in G: ``path`` (world.paths.Path), ``lanes`` [highway-env lane index],
    ``start_s`` / ``goal_s`` (m along the path), ``destination`` (node or None)."""

    path: Path
    lanes: list
    start_s: float
    goal_s: float
    destination: str | None

    @property
    def length_m(self) -> float:
        return float(self.goal_s - self.start_s)


def lane_chain(network, start_index, destination: str | None) -> list:
    """The lanes highway-env's route planner follows from ``start_index`` to ``destination``."""
    chain = [tuple(start_index)]
    if destination is not None and start_index[1] != destination:
        path = network.shortest_path(start_index[1], destination)
        if not path:
            raise ValueError(f"highway-env road: no path from node {start_index[1]!r} to destination {destination!r}")
        for to in path[1:]:
            _from, _to, _id = chain[-1]
            lane = network.get_lane(chain[-1])
            next_id, _ = network.next_lane_given_next_road(_from, _to, _id, to, None, lane.position(lane.length, 0))
            chain.append((_to, to, next_id))
    return chain


def _tail(network, last_index, metres: float) -> list:
    """Lanes after ``last_index`` (highway-env's next_lane, no route) covering ``metres``."""
    out, index, covered = [], tuple(last_index), 0.0
    while covered < metres and index[1] in network.graph:
        lane = network.get_lane(index)
        nxt = network.next_lane(index, route=None, position=lane.position(lane.length, 0))
        if nxt == index or nxt in out:
            break
        out.append(nxt)
        covered += network.get_lane(nxt).length
        index = nxt
    return out


def _centreline(network, lanes) -> np.ndarray:
    pts = []
    for index in lanes:
        lane = network.get_lane(index)
        s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / LINE_SPACING_M)) + 1))
        pts.append(np.array([lane.position(si, 0.0) for si in s]))
    return hw_to_global(np.concatenate(pts))


def build_route(env, sc: Scenario, ego_origin_g: np.ndarray) -> HighwayRoute:
    """The route of the env's ego right after reset (its lane, the scenario's destination)."""
    network = env.road.network
    ego = env.vehicle
    lanes = lane_chain(network, ego.lane_index, sc.destination)
    kind, _, arg = sc.goal.partition(":")
    if kind == "ahead":
        # One long lane (highway-v0: 10 km); keep the stretch around the ego only.
        lane = network.get_lane(lanes[0])
        s0 = lane.local_coordinates(ego.position)[0]
        s = np.arange(max(0.0, s0 - 20.0), min(lane.length, s0 + float(arg) + TAIL_M) + 1e-9, LINE_SPACING_M)
        path = Path(hw_to_global(np.array([lane.position(si, 0.0) for si in s])))
        start_s = float(path.project(ego_origin_g)[0])
        return HighwayRoute(path, lanes, start_s, start_s + float(arg), sc.destination)
    tail = _tail(network, lanes[-1], TAIL_M)
    path = Path(_centreline(network, lanes + tail))
    start_s = float(path.project(ego_origin_g)[0])
    before_last = float(sum(network.get_lane(i).length for i in lanes[:-1]))
    if kind == "end":
        goal_s = before_last + float(network.get_lane(lanes[-1]).length)
    elif kind == "exit":
        goal_s = before_last + float(arg)
    elif kind == "x":
        goal_point = np.array([float(arg), -network.get_lane(lanes[-1]).position(0.0, 0.0)[1]])
        goal_s = float(path.project(goal_point)[0])
    else:
        raise ValueError(f"scenario {sc.env_id}: goal {sc.goal!r}; expected end, exit:M, x:M or ahead:M")
    return HighwayRoute(path, lanes, start_s, goal_s, sc.destination)
