"""The navigation command: VAD's rule on the expert future (default) or on the route
(``command_source``), and the pairs' arms sharing the factual arm's command."""

from __future__ import annotations

import numpy as np
import pytest

from causalvad.config import ConfigError, apply_overrides
from causalvad.geometry import command_from_future
from causalvad.world.command import route_command
from causalvad.world.config import WorldConfig, world_preset
from causalvad.world.generate import _meta_config, generate_shard
from causalvad.world.paths import Path as RoutePath
from causalvad.world.roads import junction_road


def _cfg(*over):
    return apply_overrides(world_preset("smoke"), ["sensors=[raster]", *over])


def test_route_command_reads_the_route_at_the_current_speed():
    road = junction_road(0.0, ("E", "N", "W", "S"))
    left = road.routes["left"]
    s_junction = float(left.project(np.array([0.0, 0.0]))[0])
    xy, yaw = left.pose(s_junction - 20.0)  # 20 m before the junction centre, heading into it
    assert route_command(left, xy, yaw, speed=10.0, horizon_s=3.0) == 1  # 30 m ahead: round the corner
    assert route_command(left, xy, yaw, speed=3.0, horizon_s=3.0) == 2  # 9 m ahead: still straight
    assert route_command(left, xy, yaw, speed=0.0, horizon_s=3.0) == 2  # stopped
    right = road.routes["right"]
    xy, yaw = right.pose(float(right.project(np.array([0.0, 0.0]))[0]) - 15.0)
    assert route_command(right, xy, yaw, speed=10.0, horizon_s=3.0) == 0
    line = RoutePath(np.stack([np.zeros(50), np.arange(50.0) * 4.0], axis=1))
    assert route_command(line, np.array([0.0, 10.0]), np.pi / 2, speed=12.0, horizon_s=3.0) == 2


def test_command_source_picks_the_rule_and_is_recorded():
    future = generate_shard(_cfg(), "train", 0, 20)
    assert all(s.command == command_from_future(s.ego_future) for s in future)
    route = generate_shard(_cfg("command_source=route"), "train", 0, 20)
    # Only the command may differ: the same scenes, the same futures.
    assert [s.token for s in route] == [s.token for s in future]
    assert all(np.array_equal(a.ego_future, b.ego_future) for a, b in zip(route, future))
    assert set(s.command for s in route) <= {0, 1, 2}
    assert "command_source" not in _meta_config(_cfg())  # old stores' manifests still match
    assert _meta_config(_cfg("command_source=route"))["command_source"] == "route"
    with pytest.raises(ConfigError, match="command_source"):
        WorldConfig(command_source="navigation").validate()
    with pytest.raises(ConfigError, match="route_command_horizon_s"):
        WorldConfig(route_command_horizon_s=0.0).validate()


def test_route_commands_follow_the_route_in_a_turning_scene():
    # Shard 0 of the smoke world at straight_bias=0 holds a right-turning scene: its route
    # commands say right at some frames, never left; where the expert brakes into the turn its
    # own future (the default command) can still say straight.
    samples = generate_shard(_cfg("command_source=route", "straight_bias=0"), "train", 0, 20)
    turning = [s for s in samples if s.context["maneuver"] == "right"]
    assert turning and {s.command for s in turning} == {0, 2}
    assert all(s.command == 2 for s in samples if s.context["maneuver"] == "straight")


@pytest.mark.parametrize("name", ["lead_braking", "crossing_traffic"])
def test_pair_arms_share_the_factual_command(name):
    from causalvad.world.pairs import Drop, make_pair, pairs_preset

    cfg, pcfg = _cfg(), pairs_preset("smoke")
    kept = 0
    for attempt in range(30):
        try:
            (fact, inter), _, _ = make_pair(cfg, pcfg, name, 0, attempt, attempt)
        except Drop:
            continue
        kept += 1
        assert inter.command == fact.command
        assert inter.context["own_command"] in (0, 1, 2)
        assert inter.context["own_command"] == command_from_future(inter.ego_future)  # its own, recorded
        if kept == 3:
            break
    assert kept >= 1
