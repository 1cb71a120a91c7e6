"""Paired interventions from the Causal Driving World's SCM: (factual, do(X=x)) scenes as stores.

``causalvad interventions --data WORLD --out PAIRS`` reads the world's ``WorldConfig`` (the
train manifest's ``meta.config``: knobs, sensors, raster settings) and writes, per intervention
of ``causalvad.world.interventions``, a store split ``PAIRS/NAME`` of pairs of ordinary
``DrivingSample``s, factual then intervened, and ``PAIRS/pairs.json`` (kinds, counts, drops).

Random streams. Attempt ``a`` of shard ``j`` of intervention X draws from
``SeedSequence([world seed, pairs seed, crc32(X), j, a, c])``: c=0 is the world stream (the base
scene: latents, layout, agents; drawn once and shared by both arms, the intervened arm gets
copies of its specs), c=1 the intervention's own stream (what do() adds or changes), c=2 the
sensor stream, the same for both arms. Raster noise is drawn over the whole grid
(``common_noise``), so the arms' sensors differ only where their content does. Same seed ->
byte-identical stores; shards are independent, so a re-run skips the finished ones, and pair
i is the same whatever the number of pairs asked for (for one ``pairs_per_shard``).

Base scenes: the val split's latents (the oracle world's when the world is ``decorrelated``),
redrawn until the road fits the intervention, with the ego starting in equilibrium (as the
counterfactual suites) and no event of the intervention's own kind (``Base.force``):

* jaywalker: straight or curved road (mid-block), no crosswalk on it, no jaywalker;
* lead_braking: mid-block, no braking lead, and a lead car in range (0-28 m ahead) at t_k;
* cut_in: mid-block, no cut-in; crossing_traffic: a junction, no crossing traffic, nobody
  crossing at its crosswalks, no jaywalker;
* crosswalk_pedestrian: a road with a crosswalk on the route (a junction's, or mid-block),
  nobody crossing at crosswalks and no jaywalker;
* crosswalk_paint: mid-block, no crosswalk, no jaywalker; empty_junction: a straight road, no
  crosswalk; cones_off_route / barriers_off_route: mid-block, no cones / no barriers (nor
  construction vehicle); parked_cars: mid-block; sidewalk_pedestrians: mid-block, no
  pedestrians; weather: any val scene.

Key frame: frame ``key_frame`` (default 0: t_k = 2 s, 2 s of history) of the scene, except
for the anchored interventions (crossing_traffic: the junction; crosswalk_pedestrian: the
crosswalk), whose key frame is the first one with the anchor at most ``anchor_max_m`` ahead
along the route (ego origin to junction centre / crosswalk centre), and at least
``anchor_min_m`` (else the base is redrawn). Scenes run only to t_k + 3 s future + 2 s (the
expert's look-ahead), which leaves the expert's future exactly as in the full scene.

Same past: the intervened arm replays the factual ego's track through step i_k + 1 (state and
controls at the key step: ego history, status and CAN bus are identical) and the expert
drives from there (``simulate_expert(replay=...)``), so it reacts 0.1 s after t_k.

Same command: both arms carry the factual arm's navigation command. With the world's
``command_source=future`` (VAD's +-2 m rule on each sample's own expert future) the intervened
arm's own command could differ, and the input would then carry part of the response; it is
kept in the intervened arm's context as ``own_command`` (0 right, 1 left, 2 straight). With
``command_source=route`` the two are equal by construction (``causalvad.world.command``).

Kept pairs, else dropped with a reason: ``scene_failed`` (no collision-free expert),
``intervened_removed`` (a repair removed the intervened agent: the expert would hit it),
``repair_mismatch`` (a repair removed another agent in one arm only), ``other_agent_changed``
(another agent's track differs: never by construction, checked anyway; followers, which follow
the ego, are compared up to the key frame only), ``agent_overlap`` / ``agent_in_arms`` (no
placement found), ``no_base`` (no suitable base in ``base_tries`` draws), ``weak_response``
(causal: expert response < ``response_floor``), ``expert_responded`` (spurious: response >=
``spurious_tolerance``). Expert response (m): max over the 6 future steps of the distance
between the two expert futures (both in the shared key-frame ego frame).
"""

from __future__ import annotations

import copy
import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from causalvad.config import ConfigError
from causalvad.geometry import FUTURE_STEPS
from causalvad.world.agents import simulate_agents
from causalvad.world.config import WorldConfig
from causalvad.world.expert import simulate_expert
from causalvad.world.frames import EgoFrame, build_frames
from causalvad.world.interventions import INTERVENTIONS, JUNCTIONS, Factual, Unplaceable, crosswalk_ahead, lead_index
from causalvad.world.latents import draw_latents
from causalvad.world.oracle import oracle_latents
from causalvad.world.scenario import build_scene
from causalvad.world.simulate import SceneFailed, SimulatedScene, cone_positions, run_scene

GENERATOR = "causalvad.world.pairs/3"  # /2: both arms carry the factual arm's command; /3: each arm is a scene of its own
HORIZON_STEPS = 20  # the expert's look-ahead (2 s at 10 Hz) kept after the last future step


@dataclass
class PairsConfig:
    """Paired-interventions generator settings (metres, seconds).

    pairs: kept pairs per intervention; pairs_per_shard: pairs per store shard (2 samples each);
    response_floor: a causal pair is kept when the expert response >= this; spurious_tolerance:
    a spurious pair is kept when it is < this; onset_lead_s: how long before t_k an intervened
    cause starts (``causalvad.world.interventions``); key_frame: key frame index of the
    un-anchored interventions (t_k = 2 + 0.5 key_frame s); anchor_min_m / anchor_max_m: the
    anchored key frame (see the module docstring); placement_tries: placements drawn per
    added object; base_tries: base scenes drawn per attempt; max_attempts_per_pair: a shard
    gives up after this many attempts per pair it must keep.
    """

    seed: int = 0
    pairs: int = 200
    pairs_per_shard: int = 50
    response_floor: float = 0.5
    spurious_tolerance: float = 0.01
    onset_lead_s: float = 1.0
    key_frame: int = 0
    anchor_min_m: float = 16.0
    anchor_max_m: float = 30.0
    placement_tries: int = 16
    base_tries: int = 60
    max_attempts_per_pair: int = 25

    def validate(self, world: WorldConfig | None = None) -> "PairsConfig":
        for name in ("pairs", "pairs_per_shard", "placement_tries", "base_tries", "max_attempts_per_pair"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) <= 0:
                raise ConfigError(f"interventions config field {name!r} is {getattr(self, name)!r}; expected a positive integer")
        for name in ("response_floor", "spurious_tolerance", "onset_lead_s", "anchor_min_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"interventions config field {name!r} is {getattr(self, name)}; expected >= 0")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"interventions config field 'seed' is {self.seed!r}; expected 0 or a positive integer")
        if self.anchor_max_m <= self.anchor_min_m:
            raise ConfigError(f"interventions config fields 'anchor_min_m'/'anchor_max_m' are {self.anchor_min_m}/{self.anchor_max_m}; expected min < max")
        if self.onset_lead_s > 2.0:
            raise ConfigError(f"interventions config field 'onset_lead_s' is {self.onset_lead_s}; expected <= 2 (the history simulated before t_k)")
        if world is not None and not 0 <= self.key_frame < world.min_frames:
            raise ConfigError(f"interventions config field 'key_frame' is {self.key_frame}; expected 0..{world.min_frames - 1} "
                              f"(the world's scenes have at least min_frames={world.min_frames} key frames)")
        return self


PRESETS = {
    "smoke": dict(pairs=4, pairs_per_shard=2),  # seconds, for tests
    "nano": dict(pairs=200, pairs_per_shard=50),  # the audit's default
}


def pairs_preset(name: str) -> PairsConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown interventions preset {name!r}; valid presets: {', '.join(PRESETS)}")
    return PairsConfig(**PRESETS[name]).validate()


def check_interventions(names) -> list[str]:
    names = list(names) if names else list(INTERVENTIONS)
    bad = [n for n in names if n not in INTERVENTIONS]
    if bad:
        raise ConfigError(f"unknown intervention {bad[0]!r}; valid interventions: {', '.join(INTERVENTIONS)}")
    return list(dict.fromkeys(names))


# --- one pair ---------------------------------------------------------------------------------

class Drop(Exception):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _key_step(scene, k: int) -> int:
    return int(round(2.0 / scene.dt)) + k * int(round(0.5 / scene.dt))


def _truncate(scene, steps: int):
    """``scene`` simulated for ``steps`` steps only (agents' schedules cut to fit)."""

    def cut(sp):
        out = copy.copy(sp)
        out.v_des = None if sp.v_des is None else sp.v_des[:steps].copy()
        out.d_profile = None if sp.d_profile is None else sp.d_profile[:steps].copy()
        return out

    return dataclasses.replace(scene, steps=steps, specs=[cut(sp) for sp in scene.specs], followers=[cut(sp) for sp in scene.followers])


def _anchor_ahead(sim, anchor: str, step: int) -> float | None:
    """Metres along the route from the ego origin at ``step`` to the anchor ahead, or None."""
    scene = sim.scene
    ego_s = float(scene.route.project(sim.ego.xy[step])[0])
    if anchor == "junction":
        return None if scene.road.junction is None else float(scene.route.project(scene.road.junction)[0]) - ego_s
    cw = crosswalk_ahead(scene, ego_s)
    return None if cw is None else float(scene.route.project(cw.centre)[0]) - ego_s


def _anchored_frame(sim, anchor: str, num_frames: int, pcfg: PairsConfig) -> int | None:
    for k in range(num_frames):
        ahead = _anchor_ahead(sim, anchor, _key_step(sim.scene, k))
        if ahead is None:
            return None
        if ahead <= pcfg.anchor_max_m:
            return k if ahead >= pcfg.anchor_min_m else None
    return None


def _lead_in_range(sim, step: int) -> bool:
    lead = [r for r, sp in enumerate(sim.tracks.specs) if sp.role == "lead"]
    if not lead:
        return False
    y = EgoFrame(sim.ego.xy[step], sim.ego.yaw[step]).points(sim.tracks.xy[lead[0], step])[1]
    return 0.0 < y <= 28.0


def _preview(scene):
    """The whole scene simulated once without repairs: enough to choose the key frame (the cut
    scene's factual arm is checked again)."""
    tracks = simulate_agents(scene.specs, scene.steps, scene.dt)
    ego = simulate_expert(scene.route, tracks, scene.steps, scene.dt, scene.cruise, scene.v0, scene.s0, cone_positions(scene.specs))
    return SimulatedScene(scene, ego, tracks)


def draw_base(rng, cfg: WorldConfig, pcfg: PairsConfig, base, split: str = "val", full_length: bool = False):
    """(base scene, its factual simulation, key frame, key step, redraws) for an intervention's
    ``Base``, from ``split``'s latents; the scene is cut after the key frame's future unless
    ``full_length`` (the world's onset scenes keep all their frames)."""
    draw = oracle_latents if getattr(cfg, "decorrelated", False) else draw_latents
    force = dict(base.force)
    if force.get("ped_at_crosswalk") is False:  # the exposure oracle's crosswalk pedestrians cross at its anchor
        force["cross_at_anchor"] = False
    if force.get("lead_braking") is False:
        force["brake_at_anchor"] = False
    for redraw in range(pcfg.base_tries):
        num_frames = int(rng.integers(cfg.min_frames, cfg.max_frames + 1))
        latents = draw(rng, cfg, split, num_frames)
        if latents.road_type not in base.roads:
            continue
        if base.crosswalk and not (latents.road_type in JUNCTIONS or latents.midblock_crosswalk):
            continue
        scene = build_scene(rng, cfg, dataclasses.replace(latents, equilibrium_start=True, **force))
        lead = lead_index(scene)
        if base.lead and (lead is None or scene.specs[lead].s0 - scene.s0 > 30.0):
            continue  # no lead, or one that will not be in range (an equilibrium start keeps the gap)
        try:
            k = pcfg.key_frame
            if base.anchor:
                k = _anchored_frame(_preview(scene), base.anchor, num_frames, pcfg)
                if k is None:
                    continue
            step = _key_step(scene, k)
            if not full_length:
                scene = _truncate(scene, min(scene.steps, step + FUTURE_STEPS * int(round(0.5 / scene.dt)) + HORIZON_STEPS + 1))
            factual = run_scene(scene, cfg.collision_margin)
        except SceneFailed:
            raise Drop("scene_failed") from None
        if base.anchor and not pcfg.anchor_min_m <= (_anchor_ahead(factual, base.anchor, step) or -1.0) <= pcfg.anchor_max_m:
            continue  # a repair moved the ego: the anchor is out of the window in the factual arm
        if base.lead and not _lead_in_range(factual, step):
            continue
        return scene, factual, k, step, redraw
    raise Drop("no_base")


def other_agents_differ(fact, inter, base, edit, step: int) -> str | None:
    """Why the two arms' agents other than the intervened one are not the same, or None."""
    n_base = len(base.specs)

    def keys(sim, scene):
        pos = {id(sp): ("a", j) for j, sp in enumerate(scene.specs)}
        pos.update({id(sp): ("f", j) for j, sp in enumerate(scene.followers)})
        return {pos[id(sp)]: row for row, sp in enumerate(sim.tracks.specs)}

    rows_f, rows_i = keys(fact, base), keys(inter, edit.scene)
    touched = {("a", j) for j in edit.changed} | {("a", n_base + j) for j in range(len(edit.added))}
    if not touched <= set(rows_i):
        return "intervened_removed"
    if set(rows_f) - touched != set(rows_i) - touched:
        return "repair_mismatch"
    for key in set(rows_f) - touched:
        last = step + 2 if key[0] == "f" else None  # followers react to the ego after the key frame
        for name in ("xy", "yaw", "speed"):
            a = getattr(fact.tracks, name)[rows_f[key], :last]
            b = getattr(inter.tracks, name)[rows_i[key], :last]
            if not np.allclose(a, b, rtol=0.0, atol=1e-9):
                return "other_agent_changed"
    return None


def expert_response(fact, inter, step: int) -> float:
    """Max over the 6 future key steps of the distance (m) between the two experts' positions."""
    per_step = int(round(0.5 / fact.scene.dt))
    fut = step + per_step * np.arange(1, FUTURE_STEPS + 1)
    return float(np.linalg.norm(fact.ego.xy[fut] - inter.ego.xy[fut], axis=-1).max())


def run_intervened(cfg: WorldConfig, factual: Factual, apply) -> tuple[SimulatedScene, float]:
    """(the intervened arm's simulation, the expert's response m) of ``apply`` (Factual -> Edit):
    the ego replays the factual arm through the key step; raises Drop(reason)."""
    try:
        edit = apply(factual)
        inter = run_scene(edit.scene, cfg.collision_margin, replay=factual.sim.ego, replay_steps=factual.step + 1)
    except Unplaceable as e:
        raise Drop(e.reason) from None
    except SceneFailed:
        raise Drop("scene_failed") from None
    reason = other_agents_differ(factual.sim, inter, factual.scene, edit, factual.step)
    if reason:
        raise Drop(reason)
    return inter, expert_response(factual.sim, inter, factual.step)


def make_pair(cfg: WorldConfig, pcfg: PairsConfig, name: str, shard: int, attempt: int, pair_id: int):
    """-> ([factual, intervened] DrivingSamples, response m, base redraws); raises Drop(reason)."""
    iv = INTERVENTIONS[name]
    key = [int(cfg.seed), int(pcfg.seed), zlib.crc32(name.encode()), shard, attempt]
    base, fact, k, step, redraws = draw_base(np.random.default_rng(np.random.SeedSequence(key + [0])), cfg, pcfg, iv.base)
    factual = Factual(base, fact, step, np.random.default_rng(np.random.SeedSequence(key + [1])), pcfg.onset_lead_s, pcfg.placement_tries)
    inter, response = run_intervened(cfg, factual, iv.apply)
    if iv.kind == "causal" and response < pcfg.response_floor:
        raise Drop("weak_response")
    if iv.kind == "spurious" and response >= pcfg.spurious_tolerance:
        raise Drop("expert_responded")
    scene_name = f"{name}-{pair_id:05d}"
    samples = []
    for arm, sim in (("factual", fact), ("intervened", inter)):
        sample = build_frames(sim, cfg, name, pair_id, scene_name, k + 1, cfg.sensors, np.random.SeedSequence(key + [2]),
                              first_frame=k, common_noise=True)[0]
        sample.context.update(pair_id=int(pair_id), arm=arm, intervention=name, intervention_kind=iv.kind,
                              expert_response=response)
        if getattr(cfg, "decorrelated", False):
            sample.context["scene_decorrelated"] = True
        # Each arm a scene of its own: a temporal planner must not take the factual arm for the
        # intervened arm's previous frame (``pairs_store.open_pair_split`` does the same for older folders).
        samples.append(sample.replace(token=f"{scene_name}-{arm}", scene=f"{scene_name}-{arm}"))
    a, b = samples
    # No leak through the command: with command_source=future each arm's command reads its own
    # expert future, so the intervened arm's would carry part of the response. Both arms take
    # the factual arm's; the intervened arm keeps its own in the context ("own_command").
    b.context["own_command"] = int(b.command)
    samples[1] = b = b.replace(command=a.command)
    for field in ("ego_pose", "ego_history", "ego_status", "can_bus"):
        if not np.array_equal(getattr(a, field), getattr(b, field)):  # the replay guarantees it
            raise RuntimeError(f"pair {scene_name}: field {field!r} differs between the arms (the ego's past must be shared)")
    return samples, response, redraws


def generate_shard(cfg: WorldConfig, pcfg: PairsConfig, name: str, shard: int, num_pairs: int):
    """-> (2 * num_pairs samples, stats {attempts, kept, dropped, base_redraws, responses})."""
    samples, dropped, responses, redraws = [], {}, [], 0
    attempt = 0
    while len(responses) < num_pairs:
        if attempt >= pcfg.max_attempts_per_pair * num_pairs:
            raise RuntimeError(f"intervention {name!r} shard {shard}: only {len(responses)} of {num_pairs} pairs after "
                               f"{attempt} attempts (dropped: {dropped}); raise max_attempts_per_pair or check the world config")
        try:
            pair, response, n = make_pair(cfg, pcfg, name, shard, attempt, shard * pcfg.pairs_per_shard + len(responses))
            samples += pair
            responses.append(response)
            redraws += n
        except Drop as e:
            dropped[e.reason] = dropped.get(e.reason, 0) + 1
        attempt += 1
    return samples, {"attempts": attempt, "kept": num_pairs, "dropped": dict(sorted(dropped.items())),
                     "base_redraws": redraws, "responses": responses}
