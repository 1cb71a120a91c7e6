"""The structural causal model of a scene, second half: road, route and agents from its latents.

``world.latents`` draws a scene's latent variables per split (where every confounder knob acts);
``build_scene`` turns them into a ``Scene``: the road map and the ego's route, its start, and
the agents with their behaviours (the lead and its braking, crossing traffic, pedestrians and
jaywalkers, the cut-in, construction zones, parked and oncoming traffic). The expert and the
agents' IDM (``world.simulate``) then drive it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from causalvad.world.agents import (
    CLASS,
    SIZES,
    AgentSpec,
    lane_change_profile,
    speed_schedule,
)
from causalvad.world.config import WorldConfig
from causalvad.world.expert import EGO_FRONT, IDM_S0, IDM_T
from causalvad.world.latents import Latents, draw_choice
from causalvad.world.paths import Path
from causalvad.world.roads import (
    HALF_WIDTH,
    JUNCTION_HALF,
    LANE_WIDTH,
    RoadMap,
    curve_road,
    junction_road,
    straight_road,
)

HISTORY_S = 2.0
FUTURE_S = 3.0


@dataclass
class Scene:
    """A drawn scene before simulation: road, ego route and start, agents (followers apart)."""

    latents: Latents
    road: RoadMap
    route: Path
    s0: float
    v0: float
    cruise: float
    steps: int
    dt: float
    specs: list = field(default_factory=list)
    followers: list = field(default_factory=list)
    junction_s: float | None = None  # route arclength of the junction centre


def _vehicle_class(rng, allow_big=True):
    names = ["car", "truck", "bus", "trailer", "motorcycle", "bicycle"]
    probs = np.array([0.66, 0.1, 0.05, 0.03, 0.07, 0.09])
    if not allow_big:
        probs[1:4] = 0
    probs = probs / probs.sum()
    return draw_choice(rng, names, probs)


def jittered_size(rng, size, scale=0.08):
    """``size`` with each dimension scaled by U(1 - scale, 1 + scale)."""
    return tuple(float(x * rng.uniform(1 - scale, 1 + scale)) for x in size)


def build_scene(rng: np.random.Generator, cfg: WorldConfig, latents: Latents) -> Scene:
    """Lay out the road, the ego route and every agent the latents call for."""
    dt = 1.0 / cfg.sim_hz
    total = HISTORY_S + (latents.num_frames - 1) * 0.5 + FUTURE_S
    steps = int(round(total / dt)) + 1
    t_frames = (HISTORY_S, HISTORY_S + (latents.num_frames - 1) * 0.5)
    cruise = latents.cruise
    # When, as a share of the scene, the ego would reach the junction or bend at cruise speed:
    # turns come early because the expert slows down for them.
    frac = rng.uniform(0.05, 0.3) if latents.maneuver != "straight" else rng.uniform(0.3, 0.6)
    reach = cruise * total * frac * 0.85

    # Road and route.
    if latents.road_type in ("intersection", "t_junction"):
        road = junction_road(0.0, latents.arms)
        route = road.routes[latents.maneuver]
        junction_s = float(route.project(np.array([0.0, 0.0]))[0])
        s0 = junction_s - JUNCTION_HALF - reach
    elif latents.road_type == "curve":
        if latents.maneuver == "straight":
            radius, angle = rng.uniform(250, 500), np.deg2rad(rng.uniform(8, 20))
        else:
            radius, angle = rng.uniform(20, 40), np.deg2rad(rng.uniform(70, 100))
        direction = 1 if latents.maneuver == "left" else (-1 if latents.maneuver == "right" else int(rng.choice([-1, 1])))
        cw_y = -reach * rng.uniform(0.3, 0.7) if latents.midblock_crosswalk else None
        road = curve_road(0.0, radius, angle, direction, cw_y)
        route = road.routes["straight"]
        junction_s = None
        s0 = float(route.project(np.array([LANE_WIDTH / 2, 0.0]))[0]) - reach
    else:
        cw_y = -reach * rng.uniform(0.0, 0.6) if latents.midblock_crosswalk else None
        road = straight_road(cw_y)
        route = road.routes["straight"]
        junction_s = None
        s0 = float(route.project(np.array([LANE_WIDTH / 2, 0.0]))[0]) - reach
    scene = Scene(latents, road, route, float(s0), cruise, cruise, steps, dt, junction_s=junction_s)
    limit_box = (junction_s - JUNCTION_HALF - 12.0) if junction_s is not None else np.inf

    def ego_s_at(t):  # where the ego would be at time t driving at cruise
        return s0 + cruise * t

    # Which group carries lane 1 of the ego's direction: the route itself when it goes straight.
    if latents.road_type in ("intersection", "t_junction") and latents.maneuver != "straight":
        lane1_name = next(g for g in road.groups if g.startswith("S->"))
        lane1_path = road.groups[lane1_name]
    else:
        lane1_name, lane1_path = "ego", route
    specs: list[AgentSpec] = []
    taken: dict[tuple, list] = {}
    conflicts: dict[str, tuple] = {}

    def _clear_of_ego(path, group, s_start, v):
        """Background traffic crossing the ego's path passes it >= 4 s away from the ego, so
        that only the drawn ``crossing_traffic`` latent makes the expert yield."""
        if group not in conflicts:
            conflicts[group] = first_conflict(path, route)
        s_path, s_route = conflicts[group]
        if s_path is None or s_path < s_start:
            return True
        t_car = (s_path - s_start) / max(v, 0.5)
        t_ego = (s_route - s0) / cruise
        return abs(t_car - t_ego) > 4.0

    def free(group, lane, s, length, gap=6.0):
        for s_other, l_other in taken.get((group, lane), []):
            if abs(s - s_other) < (length + l_other) / 2 + gap:
                return False
        return True

    def add_vehicle(role, path, group, s_start, lane, v, name=None, v_des=None, d_profile=None, b_max=4.0, big=True, **tags):
        name = name or _vehicle_class(rng, allow_big=big)
        size = jittered_size(rng, SIZES[name])
        if not free(group, lane, s_start, size[1]):
            return None
        if role in ("background", "turning") and group not in ("ego", lane1_name) and not _clear_of_ego(path, group, s_start, v):
            return None
        if name in ("bicycle",):
            v = min(v, rng.uniform(4.0, 6.0))
            if v_des is not None:
                v_des = np.minimum(v_des, v)
        spec = AgentSpec(CLASS[name], size, role, path=path, group=group, s0=float(s_start), d0=-LANE_WIDTH * lane,
                         v0=float(v), v_des=v_des if v_des is not None else np.full(steps, float(v)), b_max=b_max,
                         d_profile=d_profile, reflectivity=float(rng.uniform(0.3, 0.9)), tags=dict(tags))
        taken.setdefault((group, lane), []).append((float(s_start), size[1]))
        specs.append(spec)
        return spec

    # Construction zone in the outer lane ahead, before any junction.
    # Coupled: one zone holds barriers and cones; independent: each has its own place.
    def draw_zone():
        length = rng.uniform(14.0, 26.0)
        start = ego_s_at(rng.uniform(t_frames[0] + 1.0, t_frames[1] + 1.5)) + rng.uniform(10, 25)
        if start + length > limit_box:
            start = limit_box - length - rng.uniform(0, 10)
        return start, length

    zone_start, zone_len = draw_zone()
    cone_start, cone_len = (zone_start, zone_len) if latents.coupled else draw_zone()
    has_zone = latents.barriers or latents.cones or latents.construction_vehicle
    if has_zone:
        zone_path = lane1_path
        if latents.cones:
            n_cones = int(cone_len / 2.5) + 1
            for i in range(n_cones + 3):
                s_c = cone_start - 7.5 + 2.5 * i
                d_c = -2.1 if i >= 3 else -5.0 + (i + 1) * (5.0 - 2.1) / 4
                _add_static_on_path(specs, rng, "traffic_cone", zone_path, lane1_name, s_c, d_c, "zone")
        if latents.barriers:
            for i in range(int(zone_len / 2.6) + 1):
                _add_static_on_path(specs, rng, "barrier", zone_path, lane1_name, zone_start + 2.6 * i, -5.0, "zone", yaw_offset=np.pi / 2)
        if latents.construction_vehicle:
            _add_static_on_path(specs, rng, "construction_vehicle", zone_path, lane1_name, zone_start + zone_len / 2, -3.8, "zone")
        for start, length in {(zone_start, zone_len), (cone_start, cone_len)}:
            taken.setdefault((lane1_name, 1), []).append((start + length / 2 - 3.75, length + 7.5))

    # The lead vehicle and its braking event.
    p_lead = {"low": 0.35, "medium": 0.55, "high": 0.75}[latents.density]
    lead_speed = cruise * rng.uniform(0.85, 1.0)
    if latents.lead_braking or rng.random() < p_lead:
        if latents.equilibrium_start:
            # The expert's IDM equilibrium gap behind a lead at lead_speed: it starts steady.
            ratio = min(lead_speed / cruise, 0.97)
            gap = min(60.0, (IDM_S0_EGO + IDM_T_EGO * lead_speed) / np.sqrt(1 - ratio ** 4))
        else:
            gap = 8.0 + 1.2 * lead_speed + rng.uniform(0, 15)
        s_lead = s0 + EGO_HALF_FRONT + gap + 2.3
        schedule = None
        if latents.lead_braking:
            brake_junction = junction_s if latents.event_at_junction else None
            if latents.brake_at_anchor and latents.anchor_junction_m is not None:  # the oracle: a virtual junction
                brake_junction = s0 + latents.anchor_junction_m
            if brake_junction is not None:
                t_brake = max(0.5, (brake_junction - JUNCTION_HALF - 12.0 - s_lead) / lead_speed)
                t_brake = min(t_brake, t_frames[1])
            else:
                t_brake = rng.uniform(t_frames[0], t_frames[1] + 0.5)
            v_low = lead_speed * rng.uniform(0.0, 0.45)
            hold = rng.uniform(1.5, 4.0)
            schedule = speed_schedule(steps, dt, lead_speed, [(t_brake, v_low), (t_brake + (lead_speed - v_low) / 3.0 + hold, lead_speed)])
        # Cars or motorcycles (a bicycle would cap the speed the equilibrium start assumes).
        lead_name = "car" if latents.lead_braking or rng.random() < 0.85 else "motorcycle"
        spec = add_vehicle("lead", route, "ego", s_lead, 0, lead_speed, name=lead_name,
                           v_des=schedule, b_max=rng.uniform(2.5, 4.0) if latents.lead_braking else 4.0, big=False,
                           braking=bool(latents.lead_braking))
        if spec is not None and latents.equilibrium_start:
            scene.v0 = min(scene.v0, lead_speed)
    if not latents.equilibrium_start:
        scene.v0 = cruise * rng.uniform(0.0, 1.3)

    # The cut-in: a car in the outer lane moves in just ahead of the ego.
    if latents.cut_in:
        v_cut = scene.v0 * rng.uniform(0.6, 0.95)
        gap = rng.uniform(5.0, 12.0)
        # Before any junction: the latest cut-in time that leaves 20 m to the junction box.
        t_latest = (limit_box - 20 - (s0 + EGO_HALF_FRONT + gap + 2.3)) / max(scene.v0, 1.0)
        t_lo, t_hi = t_frames[0] - 0.5, min(t_frames[1] + 0.5, t_latest)
        t_cut = rng.uniform(t_lo, t_hi) if t_hi > t_lo else -1.0
        s_at_cut = s0 + scene.v0 * t_cut + EGO_HALF_FRONT + gap + 2.3
        if s_at_cut + 20 < limit_box and t_cut > 0.5:
            duration = rng.uniform(2.5, 3.5)
            profile = lane_change_profile(steps, dt, -LANE_WIDTH, 0.0, t_cut, duration)
            add_vehicle("cut_in", route, "ego", s_at_cut - v_cut * t_cut, 1, v_cut, name="car", d_profile=profile, big=False)

    # Crossing traffic at the junction, timed to pass the ego's path just before it arrives.
    if latents.crossing_traffic and junction_s is not None:
        crossing_groups = [g for g in road.groups if g[0] in "EW"]
        if crossing_groups:
            group = draw_choice(rng, crossing_groups)
            path = road.groups[group]
            s_car_conf, s_ego_conf = first_conflict(path, route)
            if s_car_conf is not None:
                t_ego = (s_ego_conf - s0) / cruise
                v_c = rng.uniform(7.0, 11.0)
                for j in range(int(rng.integers(1, 4))):
                    lead_time = rng.uniform(0.8, 2.5) + 2.2 * j
                    add_vehicle("crossing", path, group, s_car_conf - v_c * (t_ego - lead_time), 0, v_c, big=j > 0)

    # Pedestrians: at crosswalks, jaywalking mid-block, or walking on the sidewalk.
    if latents.pedestrians:
        _add_pedestrians(rng, scene, specs, steps, dt, t_frames, ego_s_at)

    # Background traffic.
    n_bg = {"low": rng.integers(4, 8), "medium": rng.integers(8, 14), "high": rng.integers(14, 21)}[latents.density]
    back_groups = [g for g in road.groups if g != lane1_name and not g.startswith("S->")] if latents.road_type in ("intersection", "t_junction") else ["back"]
    p_change = 0.25 * (1 - cfg.map_inertia)
    for _ in range(int(n_bg)):
        kind = rng.random()
        if kind < 0.3:  # same direction, outer lane
            s = ego_s_at(0) + rng.uniform(-25, 130)
            if junction_s is not None:
                s = min(s, limit_box - 5)
            v = cruise * rng.uniform(0.75, 1.05)
            profile = None
            if rng.random() < p_change and lane1_name == "ego":
                profile = lane_change_profile(steps, dt, -LANE_WIDTH, 0.0, rng.uniform(1, total), 3.0)
                if not _ahead_far(s, v, s0, scene.v0, rng):
                    profile = None
            add_vehicle("background", lane1_path, lane1_name, s, 1, v, d_profile=profile)
        elif kind < 0.45:  # same direction, ego lane, far ahead of the lead
            # Never slower than the ego's cruise: it does not slow the ego down.
            add_vehicle("background", route, "ego", s0 + rng.uniform(50, 140), 0, max(lead_speed, cruise) * rng.uniform(1.0, 1.05), name="car")
        else:  # oncoming / crossing roads
            if not back_groups:
                continue
            group = draw_choice(rng, back_groups)
            path = road.groups.get(group)
            if path is None:
                continue
            lane = int(rng.integers(0, 2))
            v = cruise * rng.uniform(0.75, 1.05)
            ego_on_path = float(path.project(route.pose(s0)[0])[0])
            if group == "back":
                s = ego_on_path + rng.uniform(-cruise * total - 40, 25)
            else:
                s = rng.uniform(max(0.0, path.length / 2 - 60 - v * total), path.length / 2 - 15)
            profile = None
            if rng.random() < p_change:
                profile = lane_change_profile(steps, dt, -LANE_WIDTH * lane, -LANE_WIDTH * (1 - lane), rng.uniform(1, total), 3.0)
            add_vehicle("background", path, group, s, lane, v, d_profile=profile)
    # A turning vehicle at the junction.
    if junction_s is not None and road.turn_groups and rng.random() < {"low": 0.2, "medium": 0.4, "high": 0.6}[latents.density] \
            and latents.split != "cf_empty_intersection":
        group = draw_choice(rng, sorted(road.turn_groups))
        path = road.turn_groups[group]
        v = rng.uniform(6.0, 9.0)
        add_vehicle("turning", path, "turn:" + group, rng.uniform(path.length / 2 - 60 - v * total / 2, path.length / 2 - 20), 0, v, big=False)
    # Parked vehicles beyond the curb.
    for _ in range(int(rng.integers(1, {"low": 4, "medium": 7, "high": 10}[latents.density]))):
        s = s0 + rng.uniform(-20, cruise * total + 30)
        if junction_s is not None and abs(s - junction_s) < JUNCTION_HALF + 12:
            continue
        side = rng.choice([-1, 1])
        d = -(HALF_WIDTH - LANE_WIDTH / 2 + 1.6) if side < 0 else (HALF_WIDTH + LANE_WIDTH / 2 + 1.6)
        name = draw_choice(rng, ("car", "car", "car", "truck", "trailer"))
        _add_static_on_path(specs, rng, name, route, None, s, d, "parked")
    # Followers behind the ego (simulated after the expert, following it).
    followers = []
    for j in range(int(rng.integers(0, {"low": 1, "medium": 2, "high": 3}[latents.density]))):
        gap = 8.0 + 1.2 * scene.v0 + rng.uniform(0, 12) + 14.0 * j
        name = _vehicle_class(rng, allow_big=True)
        size = jittered_size(rng, SIZES[name])
        followers.append(AgentSpec(CLASS[name], size, "follower", path=route, group="ego", s0=float(s0 - gap), d0=0.0,
                                   v0=float(scene.v0), v_des=np.full(steps, cruise * 1.05), reflectivity=float(rng.uniform(0.3, 0.9))))
    scene.specs = specs
    scene.followers = followers
    return scene


EGO_HALF_FRONT = EGO_FRONT  # ego origin to front bumper (m)
IDM_S0_EGO, IDM_T_EGO = IDM_S0, IDM_T


def _ahead_far(s, v, s0, v0, rng) -> bool:
    """A background lane change is allowed only well ahead of the ego (it is not the cut-in)."""
    return s - s0 > 40.0


def _add_static_on_path(specs, rng, name, path, group, s, d, role, yaw_offset=0.0):
    size = jittered_size(rng, SIZES[name], 0.05)
    xy, yaw = path.pose(s, d)
    if group is None:
        specs.append(AgentSpec(CLASS[name], size, role, xy=xy, yaw=float(yaw), yaw_offset=yaw_offset,
                               reflectivity=float(rng.uniform(0.3, 0.9))))
    else:  # part of a lane group, so vehicles of that lane stop behind it
        specs.append(AgentSpec(CLASS[name], size, role, path=path, group=group, s0=float(s), d0=float(d), v0=0.0,
                               v_des=None, a_max=0.0, yaw_offset=yaw_offset, reflectivity=float(rng.uniform(0.3, 0.9))))


def first_conflict(path: Path, route: Path):
    """Arclengths (on ``path``, on ``route``) of the first point where the two paths meet (< 1.5 m)."""
    s_r, d_r = route.project(path.points)
    close = np.flatnonzero((np.abs(d_r) < 1.5) & (s_r > 0) & (s_r < route.length))
    if len(close) == 0:
        return None, None
    i = close[0]
    return float(path.s[i]), float(s_r[i])


def _add_pedestrians(rng, scene: Scene, specs, steps, dt, t_frames, ego_s_at):
    lat, road, route = scene.latents, scene.road, scene.route
    ped = SIZES["pedestrian"]

    def add(path, s_start, speed, t_start, role, stop_at=None):
        schedule = speed_schedule(steps, dt, 0.0, [(t_start, speed)] + ([(stop_at, 0.0)] if stop_at else []))
        v0 = speed if t_start <= 0 else 0.0
        specs.append(AgentSpec(CLASS["pedestrian"], jittered_size(rng, ped, 0.12), role, path=path, group=None, s0=float(s_start),
                               v0=v0, v_des=schedule, a_max=2.0, b_max=3.0, idm=False, reflectivity=float(rng.uniform(0.3, 0.9))))

    def crossing_path(centre, across, half):
        a = centre - (half + 1.5) * across
        b = centre + (half + 1.5) * across
        if rng.random() < 0.5:
            a, b = b, a
        return Path(np.stack([a, b]), spacing=0.25)

    def timed_crossing(path, role, earliest=0.0):
        """Reach the ego's lane when the ego would be 15-35 m short of it."""
        s_on_path, s_on_route = first_conflict(path, route)
        if s_on_path is None:
            return
        v = rng.uniform(1.0, 1.6)
        t_ego = (s_on_route - scene.s0) / scene.cruise
        t_reach = t_ego - rng.uniform(15.0, 35.0) / scene.cruise
        t_reach = max(t_reach, earliest)
        t_start = t_reach - s_on_path / v
        if t_start < 0:
            add(path, -t_start * v, v, 0.0, role)
        else:
            add(path, 0.0, v, t_start, role)

    n_cross = int(rng.integers(1, 4))
    if lat.cross_at_anchor and lat.anchor_crosswalks_m:
        _cross_at_anchor(rng, scene, n_cross, crossing_path, timed_crossing, add, t_frames)
    elif road.crosswalks and lat.ped_at_crosswalk:
        # Crosswalks on the ego's route (ahead of its start), others as decoration.
        ahead = []
        for cw in road.crosswalks:
            s_cw, d_cw = route.project(cw.centre)
            if abs(d_cw) < 4 and s_cw > scene.s0 + 10:
                ahead.append(cw)
        for j in range(n_cross):
            cw = ahead[0] if ahead and (j == 0 or rng.random() < 0.5) else road.crosswalks[int(rng.integers(len(road.crosswalks)))]
            path = crossing_path(cw.centre + rng.uniform(-0.8, 0.8) * cw.along, cw.across, cw.half_length)
            if cw in ahead and rng.random() < 0.8:
                timed_crossing(path, "pedestrian", earliest=0.5 * j)
            else:
                add(path, 0.0, rng.uniform(1.0, 1.6), rng.uniform(0, t_frames[1] + 2), "pedestrian")
    if lat.jaywalk:
        t_start = rng.uniform(t_frames[0] - 1.0, t_frames[1])
        s_cross = ego_s_at(t_start) + rng.uniform(scene.cruise ** 2 / 6.0 + 12.0, 45.0)
        xy, yaw = route.pose(s_cross, LANE_WIDTH / 2)  # the road centre line
        normal = np.array([-np.sin(yaw), np.cos(yaw)])
        path = crossing_path(xy, normal, HALF_WIDTH)
        s_on_path, _ = first_conflict(path, route)
        v = rng.uniform(1.1, 1.7)
        if s_on_path is not None:
            start = max(0.0, t_start - 0.0)
            add(path, 0.0, v, start, "jaywalker")
    # Pedestrians on the sidewalk, walking along the road.
    for _ in range(int(rng.integers(1, 4))):
        side = rng.choice([-1.0, 1.0])
        d = -(HALF_WIDTH - LANE_WIDTH / 2 + 1.5) if side < 0 else (HALF_WIDTH + LANE_WIDTH / 2 + 1.5)
        s = scene.s0 + rng.uniform(0, scene.cruise * (scene.steps * dt) + 20)
        xy_a, _ = route.pose(s, d)
        xy_b, _ = route.pose(s + rng.choice([-1, 1]) * 40.0, d)
        add(Path(np.stack([xy_a, xy_b]), spacing=0.5), 0.0, rng.uniform(0.8, 1.5), 0.0, "sidewalk")


def _cross_at_anchor(rng, scene: Scene, n_cross: int, crossing_path, timed_crossing, add, t_frames) -> None:
    """The oracle's crosswalk pedestrians (``Latents.cross_at_anchor``): drawn as the default
    world draws them at its crosswalks (the branch above), but each crosses the ego's route at
    the distance from the ego's start where its crosswalk lay on the causes' own road
    (``Latents.anchor_crosswalks_m``), with no paint there; one at a crosswalk off that road's
    route is not placed (it would not have crossed the ego's route)."""
    places = list(scene.latents.anchor_crosswalks_m)
    ahead = [i for i, m in enumerate(places) if m is not None and m > 10]  # as ``s_cw > s0 + 10`` above
    for j in range(n_cross):
        pick = ahead[0] if ahead and (j == 0 or rng.random() < 0.5) else int(rng.integers(len(places)))
        if places[pick] is None:
            continue
        xy, yaw = scene.route.pose(scene.s0 + places[pick] + rng.uniform(-0.8, 0.8), LANE_WIDTH / 2)  # the road centre line
        path = crossing_path(xy, np.array([-np.sin(yaw), np.cos(yaw)]), HALF_WIDTH)
        if pick in ahead and rng.random() < 0.8:
            timed_crossing(path, "pedestrian", earliest=0.5 * j)
        else:
            add(path, 0.0, rng.uniform(1.0, 1.6), rng.uniform(0, t_frames[1] + 2), "pedestrian")
