"""do()-interventions on a drawn scene: what each one changes, and the base scene it needs.

An intervention takes the factual arm (the base ``Scene``, its simulation and the key-frame
step) and its own random generator, and returns the intervened ``Scene`` (``Edit``): the base
agents copied in the same order, plus the agents it adds or with the one agent it changes.
It never draws from the world's stream, so adding a pedestrian shifts nothing else
(``causalvad.world.pairs`` runs both arms and checks it). Added agents have no lane group, so no
other agent follows them and they follow nobody: every other agent's track stays the same.

*Causal* interventions (the expert must respond) and where they act, at key time t_k:

* ``jaywalker``: a pedestrian stands on the ego's (right-hand) curb 14-28 m ahead, away from any
  crosswalk, and steps into the road at t_k - ``onset_lead_s``, walking across the road at
  1.1-1.7 m/s (the world's jaywalking speeds).
* ``lead_braking``: the lead car (which drove steadily) brakes from t_k - ``onset_lead_s`` to
  0-45 % of its speed with 2.5-4 m/s^2, holds 1.5-4 s, then speeds up again (the world's
  braking events).
* ``cut_in``: a car in the outer lane, its rear 4-10 m ahead of the ego's front at t_k, at
  60-95 % of the ego's speed, starts a 2.5-3.5 s lane change into the ego lane at
  t_k - ``onset_lead_s``.
* ``crossing_traffic``: a car on a crossing arm of the junction ahead reaches the ego's path
  0.5-1.5 s after t_k at 7-11 m/s (the world's crossing speeds); it drives all along, so its
  motion is visible without an onset.
* ``crosswalk_pedestrian``: a pedestrian steps onto the crosswalk ahead from the ego's curb at
  t_k - ``onset_lead_s`` and walks across it.

Why ``onset_lead_s`` (default 1 s): a cause that starts exactly at t_k is invisible in the
present frame (a lead that starts braking at t_k looks like one that does not). Starting it
earlier makes it visible: the raster's occupancy channel draws every object 0.5 s earlier at
0.5 (the motion cue) and boxes carry velocities, so at t_k the lead is already slower than the
ego, the cut-in car is moving across, the jaywalker is off the curb. The ego's own past is
replayed from the factual arm (``causalvad.world.pairs``), so the earlier onset never changes
the ego's history or status: the expert reacts from the key frame on.

*Spurious* interventions (the expert cannot respond by construction: its speed policy reads
only agents inside its corridor, cones within 3 m of its route, bends and the cruise speed):

* ``crosswalk_paint``: a painted crossing 8-28 m ahead, with nobody on it;
* ``empty_junction``: the map around a point 12-30 m ahead becomes a 4-way intersection (70 %)
  or a T-junction with one side arm; the ego's straight route and every agent are kept (the
  road's map elements are swapped, not its lanes); redrawn if an agent would stand in a new arm;
* ``cones_off_route`` / ``barriers_off_route``: a row of 4-8 cones / 2-5 barriers 0.4-1.5 m
  beyond either curb (more than 5 m from the route, so the cone rule at 3 m cannot fire);
* ``parked_cars``: 1-3 more cars parked beyond the curb (the world's parking offsets);
* ``sidewalk_pedestrians``: 1-3 pedestrians walking along the sidewalk (the world's offsets);
* ``weather``: the weather level moved by 0.3-0.7 (wrapping in [0, 1]): sensor noise only.

Every added object is placed so that it is in the perception range at t_k (ahead of the ego)
and overlaps no other agent during what a sample shows (t_k - 0.5 s, the motion cue, to
t_k + 3 s, the futures; the world's agents ignore each other elsewhere too); up to
``placement_tries`` placements are drawn, then the pair is dropped (``agent_overlap``). The intervened arm's latents record the do(): e.g.
``scene_jaywalk`` is true there (the frame-level context flags follow from the scene itself).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import shapely

from causalvad.geometry import box_corners
from causalvad.world.agents import CLASS, SIZES, AgentSpec, lane_change_profile, simulate_agents, speed_schedule
from causalvad.world.collision import agents_overlap
from causalvad.world.expert import CONE_RADIUS, EGO_FRONT
from causalvad.world.frames import EgoFrame, in_range
from causalvad.world.paths import Path
from causalvad.world.roads import ARM_LENGTH, HALF_WIDTH, JUNCTION_HALF, LANE_WIDTH, junction_road
from causalvad.world.scenario import Scene, first_conflict, jittered_size
from causalvad.world.simulate import SimulatedScene

MIDBLOCK = ("straight", "curve")
JUNCTIONS = ("intersection", "t_junction")
RIGHT_CURB = -(HALF_WIDTH - LANE_WIDTH / 2)  # lateral offset of the curbs from the ego route (m, left > 0)
LEFT_CURB = HALF_WIDTH + LANE_WIDTH / 2
OVERLAP_MARGIN = 0.1  # m around each box when checking that a placed object touches nothing


class Unplaceable(Exception):
    """The intervention cannot be placed in this base; ``reason`` is the drop count's key."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Base:
    """What the base scene must be: road types accepted (latents redrawn until one fits), latent
    fields forced after the draw (no competing event of the same kind), ``crosswalk``: the road
    must have one; ``anchor``: None (the configured key frame) or "junction" / "crosswalk" (the
    first key frame with it ahead, see ``pairs``); ``lead``: a lead car must be in range."""

    roads: tuple
    force: dict
    anchor: str | None = None
    crosswalk: bool = False
    lead: bool = False


@dataclass
class Factual:
    """The factual arm as an intervention sees it. ``step``: sim step of the key frame;
    ``t``: its time (s); ``ego_s`` (m, route arclength) and ``ego_v`` (m/s) there."""

    scene: Scene
    sim: SimulatedScene
    step: int
    rng: np.random.Generator
    onset_lead_s: float
    tries: int

    @property
    def t(self) -> float:
        return self.step * self.scene.dt

    @property
    def t_on(self) -> float:
        return max(0.0, self.t - self.onset_lead_s)

    @property
    def window(self) -> slice:
        """The sim steps a sample shows: 0.5 s before t_k (the motion cue) to t_k + 3 s (futures)."""
        per_step = int(round(0.5 / self.scene.dt))
        return slice(max(0, self.step - per_step), min(self.scene.steps, self.step + 6 * per_step + 1))

    @property
    def ego_s(self) -> float:
        return float(self.scene.route.project(self.sim.ego.xy[self.step])[0])

    @property
    def ego_v(self) -> float:
        return float(self.sim.ego.speed[self.step])


@dataclass
class Edit:
    """The intervened scene; ``added``: its new specs (after the base's); ``changed``: indices
    of the base specs it replaced."""

    scene: Scene
    added: list
    changed: tuple = ()


def copy_scene(scene: Scene, **latent_changes) -> Scene:
    """A copy of ``scene`` whose specs, followers and latents the intervention may edit (paths
    and the road are shared: nothing mutates them)."""

    def spec_copy(sp):
        out = copy.copy(sp)
        out.v_des = None if sp.v_des is None else sp.v_des.copy()
        out.d_profile = None if sp.d_profile is None else sp.d_profile.copy()
        out.xy = None if sp.xy is None else np.array(sp.xy, copy=True)
        out.tags = dict(sp.tags)
        return out

    return dataclasses.replace(scene, latents=dataclasses.replace(scene.latents, **latent_changes),
                               specs=[spec_copy(sp) for sp in scene.specs], followers=[spec_copy(sp) for sp in scene.followers])


def _with(f: Factual, added: list, **latent_changes) -> Edit:
    scene = copy_scene(f.scene, **latent_changes)
    scene.specs += added
    return Edit(scene, added)


def _fits(f: Factual, new: list, visible: bool = True) -> bool:
    """The new agents overlap no agent of the factual arm (nor each other) during the sample's
    window and, with ``visible``, at least one is in the perception range at the key frame."""
    tracks = simulate_agents(new, f.scene.steps, f.scene.dt)
    w, other = f.window, f.sim.tracks
    xy, yaw = tracks.xy[:, w], tracks.yaw[:, w]
    if agents_overlap(xy, yaw, tracks.size, other.xy[:, w], other.yaw[:, w], other.size, OVERLAP_MARGIN).any():
        return False
    for j in range(1, len(new)):
        if agents_overlap(xy[j:j + 1], yaw[j:j + 1], tracks.size[j:j + 1], xy[:j], yaw[:j], tracks.size[:j], OVERLAP_MARGIN).any():
            return False
    if visible:
        frame = EgoFrame(f.sim.ego.xy[f.step], f.sim.ego.yaw[f.step])
        xy = frame.points(tracks.xy[:, f.step])
        return bool((in_range(xy) & (xy[:, 1] > 0)).any())
    return True


def _pedestrian(rng, path: Path, s0: float, schedule: np.ndarray, role: str) -> AgentSpec:
    v0 = float(schedule[0])
    return AgentSpec(CLASS["pedestrian"], jittered_size(rng, SIZES["pedestrian"], 0.12), role, path=path, group=None, s0=float(s0),
                     v0=v0, v_des=schedule, a_max=2.0, b_max=3.0, idm=False, reflectivity=float(rng.uniform(0.3, 0.9)))


def _static(rng, name: str, route: Path, s: float, d: float, role: str, yaw_offset: float = 0.0) -> AgentSpec:
    xy, yaw = route.pose(s, d)
    return AgentSpec(CLASS[name], jittered_size(rng, SIZES[name], 0.05), role, xy=xy, yaw=float(yaw), yaw_offset=yaw_offset,
                     reflectivity=float(rng.uniform(0.3, 0.9)))


def _crossing_walk(f: Factual, centre: np.ndarray, across: np.ndarray, half: float, role: str) -> AgentSpec:
    """A pedestrian on the ego's curb end of a crossing line through ``centre`` that steps out at
    t_on and walks to the far sidewalk."""
    a, b = centre - (half + 1.5) * across, centre + (half + 1.5) * across
    if f.scene.route.project(a)[1] > f.scene.route.project(b)[1]:
        a, b = b, a  # start on the right-hand side of the route
    v = f.rng.uniform(1.1, 1.7)
    schedule = speed_schedule(f.scene.steps, f.scene.dt, 0.0, [(f.t_on, v)])
    return _pedestrian(f.rng, Path(np.stack([a, b]), spacing=0.25), 1.5, schedule, role)  # 1.5 m: at the curb


# --- causal -----------------------------------------------------------------------------------

def jaywalker(f: Factual) -> Edit:
    route = f.scene.route
    for _ in range(f.tries):
        near = min(26.0, max(14.0, f.ego_v ** 2 / 8.0 + 8.0))  # far enough to stop at 4 m/s^2
        s_x = f.ego_s + f.rng.uniform(near, 28.0)
        xy, yaw = route.pose(s_x, LANE_WIDTH / 2)  # on the road centre line
        spec = _crossing_walk(f, xy, np.array([-np.sin(yaw), np.cos(yaw)]), HALF_WIDTH, "jaywalker")
        if _fits(f, [spec]):
            return _with(f, [spec], pedestrians=True, jaywalk=True)
    raise Unplaceable("agent_overlap")


def crosswalk_pedestrian(f: Factual) -> Edit:
    cw = crosswalk_ahead(f.scene, f.ego_s)
    if cw is None:
        raise Unplaceable("no_anchor")
    for _ in range(f.tries):
        centre = cw.centre + f.rng.uniform(-0.8, 0.8) * cw.along
        spec = _crossing_walk(f, centre, cw.across, cw.half_length, "pedestrian")
        if _fits(f, [spec]):
            return _with(f, [spec], pedestrians=True, ped_at_crosswalk=True)
    raise Unplaceable("agent_overlap")


def lead_braking(f: Factual) -> Edit:
    j = lead_index(f.scene)
    scene = copy_scene(f.scene, lead_braking=True)
    lead = scene.specs[j]
    v_lead = float(lead.v0)
    v_low = v_lead * f.rng.uniform(0.0, 0.45)
    hold = f.rng.uniform(1.5, 4.0)
    lead.v_des = speed_schedule(scene.steps, scene.dt, v_lead, [(f.t_on, v_low), (f.t_on + (v_lead - v_low) / 3.0 + hold, v_lead)])
    lead.b_max = float(f.rng.uniform(2.5, 4.0))
    lead.tags["braking"] = True
    return Edit(scene, [], (j,))


def cut_in(f: Factual) -> Edit:
    steps, dt = f.scene.steps, f.scene.dt
    for _ in range(f.tries):
        v_cut = f.ego_v * f.rng.uniform(0.6, 0.95)
        size = jittered_size(f.rng, SIZES["car"])
        s_at_t = f.ego_s + EGO_FRONT + f.rng.uniform(4.0, 10.0) + size[1] / 2  # its centre at t_k
        profile = lane_change_profile(steps, dt, -LANE_WIDTH, 0.0, f.t_on, f.rng.uniform(2.5, 3.5))
        spec = AgentSpec(CLASS["car"], size, "cut_in", path=f.scene.route, group=None, s0=float(s_at_t - v_cut * f.t),
                         d0=-LANE_WIDTH, v0=float(v_cut), v_des=np.full(steps, float(v_cut)), d_profile=profile,
                         reflectivity=float(f.rng.uniform(0.3, 0.9)))
        if _fits(f, [spec]):
            return _with(f, [spec], cut_in=True)
    raise Unplaceable("agent_overlap")


def crossing_traffic(f: Factual) -> Edit:
    road, route = f.scene.road, f.scene.route
    groups = sorted(g for g in road.groups if g[0] in "EW")
    for _ in range(f.tries):
        if not groups:
            break
        path = road.groups[groups[int(f.rng.integers(len(groups)))]]
        s_conf, s_route = first_conflict(path, route)
        v_c = f.rng.uniform(7.0, 11.0)
        arrive = f.t + f.rng.uniform(0.5, 1.5)  # its centre reaches the ego's path then
        size = jittered_size(f.rng, SIZES["car"])
        if s_conf is None or s_route < f.ego_s + 8.0:
            continue
        spec = AgentSpec(CLASS["car"], size, "crossing", path=path, group=None, s0=float(s_conf - v_c * arrive), v0=float(v_c),
                         v_des=np.full(f.scene.steps, float(v_c)), reflectivity=float(f.rng.uniform(0.3, 0.9)))
        if _fits(f, [spec]):
            return _with(f, [spec], crossing_traffic=True)
    raise Unplaceable("agent_overlap")


# --- spurious ---------------------------------------------------------------------------------

def crosswalk_paint(f: Factual) -> Edit:
    route = f.scene.route
    peds = f.sim.tracks.labels == CLASS["pedestrian"]
    for _ in range(f.tries):
        xy, yaw = route.pose(f.ego_s + f.rng.uniform(8.0, 28.0), LANE_WIDTH / 2)
        road = dataclasses.replace(f.scene.road, elements=list(f.scene.road.elements), crosswalks=list(f.scene.road.crosswalks))
        road.add_crosswalk(xy, np.array([np.cos(yaw), np.sin(yaw)]))
        if not _touches(shapely.Polygon(road.crosswalks[-1].polygon), f.sim.tracks, peds, f.window):  # nobody on it
            edit = _with(f, [], midblock_crosswalk=True)
            edit.scene.road = road
            return edit
    raise Unplaceable("agent_overlap")


def empty_junction(f: Factual) -> Edit:
    route = f.scene.route
    everyone = np.ones(len(f.sim.tracks.labels), dtype=bool)
    for _ in range(f.tries):
        if f.rng.random() < 0.7:
            arms = ("E", "N", "W", "S")
        else:
            arms = ("S", "N", "E" if f.rng.random() < 0.5 else "W")
        centre_y = float(route.pose(f.ego_s + f.rng.uniform(12.0, 30.0))[0][1])  # the straight road runs along +y at x=0
        new_arms = [shapely.box(HALF_WIDTH, centre_y - JUNCTION_HALF, ARM_LENGTH, centre_y + JUNCTION_HALF) if a == "E" else
                    shapely.box(-ARM_LENGTH, centre_y - JUNCTION_HALF, -HALF_WIDTH, centre_y + JUNCTION_HALF)
                    for a in arms if a in "EW"]
        if _touches(shapely.union_all(new_arms), f.sim.tracks, everyone, f.window):
            continue
        layout = junction_road(centre_y, arms)
        # Map elements only: the lanes (groups, routes) stay the straight road's, so the expert's
        # route and every agent's path are the factual ones.
        road = dataclasses.replace(f.scene.road, road_type=layout.road_type, elements=layout.elements, crosswalks=layout.crosswalks,
                                   centrelines=layout.centrelines, junction=layout.junction, arms=layout.arms)
        edit = _with(f, [], road_type=layout.road_type, arms=tuple(arms))
        edit.scene.road = road
        return edit
    raise Unplaceable("agent_in_arms")


def _beyond_curb(rng) -> float:
    """A lateral offset from the route 0.4-1.5 m beyond either curb (m, left > 0)."""
    off = rng.uniform(0.4, 1.5)
    return RIGHT_CURB - off if rng.random() < 0.5 else LEFT_CURB + off


def _row(f: Factual, name: str, count: tuple, spacing: float, yaw_offset: float, **latent_changes) -> Edit:
    route = f.scene.route
    for _ in range(f.tries):
        n = int(f.rng.integers(count[0], count[1] + 1))
        d = _beyond_curb(f.rng)
        s_first = f.ego_s + f.rng.uniform(2.0, 18.0)
        row = [_static(f.rng, name, route, s_first + spacing * m, d, "off_route", yaw_offset) for m in range(n)]
        far = all(abs(route.project(sp.xy)[1]) > CONE_RADIUS + 1.0 for sp in row)
        if far and _fits(f, row):
            return _with(f, row, **latent_changes)
    raise Unplaceable("agent_overlap")


def cones_off_route(f: Factual) -> Edit:
    return _row(f, "traffic_cone", (4, 8), 2.5, 0.0, cones=True)


def barriers_off_route(f: Factual) -> Edit:
    # A row along the curb like the zone's, with a small gap between the 2.5 m barriers.
    return _row(f, "barrier", (2, 5), 2.8, np.pi / 2, barriers=True)


def parked_cars(f: Factual) -> Edit:
    route, placed = f.scene.route, []
    for _ in range(int(f.rng.integers(1, 4))):
        for _ in range(f.tries):
            d = RIGHT_CURB - 1.6 if f.rng.random() < 0.5 else LEFT_CURB + 1.6  # the world's parking offsets
            name = ("car", "car", "car", "truck", "trailer")[int(f.rng.integers(5))]
            spec = _static(f.rng, name, route, f.ego_s + f.rng.uniform(0.0, 28.0), d, "parked")
            if _fits(f, placed + [spec]):
                placed.append(spec)
                break
    if not placed:
        raise Unplaceable("agent_overlap")
    return _with(f, placed)


def sidewalk_pedestrians(f: Factual) -> Edit:
    route, steps, dt, placed = f.scene.route, f.scene.steps, f.scene.dt, []
    for _ in range(int(f.rng.integers(1, 4))):
        for _ in range(f.tries):
            d = RIGHT_CURB - 1.5 if f.rng.random() < 0.5 else LEFT_CURB + 1.5  # the world's sidewalk offsets
            heading = 1.0 if f.rng.random() < 0.5 else -1.0
            v = f.rng.uniform(0.8, 1.5)
            s_start = f.ego_s + f.rng.uniform(0.0, 28.0) - heading * v * f.t  # where it is at t=0
            line = route.pose(s_start + heading * np.linspace(0.0, 60.0, 61), d)[0]
            spec = _pedestrian(f.rng, Path(line, spacing=0.5), 0.0, speed_schedule(steps, dt, 0.0, [(0.0, v)]), "sidewalk")
            if _fits(f, placed + [spec]):
                placed.append(spec)
                break
    if not placed:
        raise Unplaceable("agent_overlap")
    return _with(f, placed, pedestrians=True)


def weather(f: Factual) -> Edit:
    level = float((f.scene.latents.weather + f.rng.uniform(0.3, 0.7)) % 1.0)
    return _with(f, [], weather=level)


# --- helpers the pair builder uses to choose bases and key frames -----------------------------

def lead_index(scene: Scene) -> int | None:
    return next((j for j, sp in enumerate(scene.specs) if sp.role == "lead"), None)


def crosswalk_ahead(scene: Scene, ego_s: float):
    """The nearest crosswalk across the ego's route ahead of arclength ``ego_s``, or None."""
    best, best_s = None, np.inf
    for cw in scene.road.crosswalks:
        s, d = scene.route.project(cw.centre)
        if abs(float(d)) < 4.0 and ego_s < float(s) < best_s:
            best, best_s = cw, float(s)
    return best


def _touches(region, tracks, rows: np.ndarray, window: slice) -> bool:
    """Some agent of ``rows`` overlaps the shapely ``region`` at some step of ``window``."""
    idx = np.flatnonzero(rows)
    if len(idx) == 0:
        return False
    corners = box_corners(tracks.xy[idx, window], tracks.yaw[idx, window], tracks.size[idx, 0:1], tracks.size[idx, 1:2])
    return bool(shapely.intersects(shapely.polygons(corners.reshape(-1, 4, 2)), region).any())


@dataclass(frozen=True)
class Intervention:
    name: str
    kind: str  # "causal" (the expert must respond) / "spurious" (it cannot)
    base: Base
    apply: object  # Factual -> Edit


_NO_PEDS = dict(pedestrians=False, ped_at_crosswalk=False, jaywalk=False)
INTERVENTIONS = {i.name: i for i in (
    Intervention("jaywalker", "causal", Base(MIDBLOCK, dict(midblock_crosswalk=False, jaywalk=False)), jaywalker),
    Intervention("lead_braking", "causal", Base(MIDBLOCK, dict(lead_braking=False), lead=True), lead_braking),
    Intervention("cut_in", "causal", Base(MIDBLOCK, dict(cut_in=False)), cut_in),
    # Nobody crossing at the junction's crosswalks either: the expert would yield to them anyway,
    # and the crossing car would drive through them (agents ignore pedestrians).
    Intervention("crossing_traffic", "causal", Base(JUNCTIONS, dict(crossing_traffic=False, ped_at_crosswalk=False, jaywalk=False),
                                                    anchor="junction"), crossing_traffic),
    Intervention("crosswalk_pedestrian", "causal", Base(MIDBLOCK + JUNCTIONS, dict(ped_at_crosswalk=False, jaywalk=False),
                                                        anchor="crosswalk", crosswalk=True), crosswalk_pedestrian),
    Intervention("crosswalk_paint", "spurious", Base(MIDBLOCK, dict(midblock_crosswalk=False, jaywalk=False)), crosswalk_paint),
    Intervention("empty_junction", "spurious", Base(("straight",), dict(midblock_crosswalk=False)), empty_junction),
    Intervention("cones_off_route", "spurious", Base(MIDBLOCK, dict(cones=False)), cones_off_route),
    Intervention("barriers_off_route", "spurious", Base(MIDBLOCK, dict(barriers=False, construction_vehicle=False)), barriers_off_route),
    Intervention("parked_cars", "spurious", Base(MIDBLOCK, {}), parked_cars),
    Intervention("sidewalk_pedestrians", "spurious", Base(MIDBLOCK, _NO_PEDS), sidewalk_pedestrians),
    Intervention("weather", "spurious", Base(MIDBLOCK + JUNCTIONS, {}), weather),
)}
