"""Run a drawn scene: agents, then the expert, then its followers; repair until collision-free.

Order matters because agents do not react to the ego (except followers): agents are simulated
first, the expert drives among their known trajectories, followers then follow the expert.
If the expert's box (grown by ``collision_margin``) touches an agent at any 10 Hz step, that
agent is removed and everything is re-simulated; the final check (polygon overlap, shapely)
must find no contact at all, or the scene is redrawn by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.world.agents import CLASS, ExternalLeaders, Tracks, simulate_agents
from causalvad.world.collision import colliding_agents
from causalvad.world.expert import EGO_LENGTH, EGO_WIDTH, EgoTrack, simulate_expert
from causalvad.world.scenario import Scene


class SceneFailed(RuntimeError):
    """The expert could not be made collision-free in this scene; the caller redraws it."""


@dataclass
class SimulatedScene:
    scene: Scene
    ego: EgoTrack
    tracks: Tracks


def cone_positions(specs) -> np.ndarray:
    """(K, 2) world positions (m) of the traffic cones among ``specs``."""
    cones = [sp for sp in specs if sp.label == CLASS["traffic_cone"]]
    if not cones:
        return np.zeros((0, 2))
    return np.stack([sp.xy if sp.path is None else sp.path.pose(sp.s0, sp.d0)[0] for sp in cones])


def run_scene(scene: Scene, margin: float, max_repairs: int = 4, replay: EgoTrack | None = None,
              replay_steps: int = 0) -> SimulatedScene:
    """Simulate ``scene``; ``replay``/``replay_steps`` give the ego a fixed past (see
    ``simulate_expert``): the expert drives only from step ``replay_steps`` on."""
    specs = list(scene.specs)
    route = scene.route
    for _ in range(max_repairs):
        tracks = simulate_agents(specs, scene.steps, scene.dt)
        ego = simulate_expert(route, tracks, scene.steps, scene.dt, scene.cruise, scene.v0, scene.s0, cone_positions(specs),
                              replay=replay, replay_steps=replay_steps)
        hit = colliding_agents(ego.xy, ego.yaw, tracks.xy, tracks.yaw, tracks.size, margin)
        if not hit.any():
            break
        specs = [sp for sp, h in zip(specs, hit) if not h]
    else:
        raise SceneFailed("expert collides after repairs")
    # Followers: the ego is their external leader, in the coordinates of its own route.
    followers = list(scene.followers)
    while followers:
        ego_s, ego_d = route.project(ego.xy)
        external = ExternalLeaders(["ego"], ego_s[None], ego_d[None], ego.speed[None], np.array([EGO_LENGTH + 1.0]), np.array([EGO_WIDTH]))
        ftracks = simulate_agents(followers, scene.steps, scene.dt, external)
        hit = colliding_agents(ego.xy, ego.yaw, ftracks.xy, ftracks.yaw, ftracks.size, margin)
        if not hit.any():
            tracks = Tracks.concat([tracks, ftracks])
            break
        followers = [sp for sp, h in zip(followers, hit) if not h]
    if colliding_agents(ego.xy, ego.yaw, tracks.xy, tracks.yaw, tracks.size, 0.0).any():
        raise SceneFailed("final collision check failed")
    return SimulatedScene(scene, ego, tracks)
