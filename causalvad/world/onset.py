"""Onset scenes: train/val scenes that hold a cause which starts before a key frame while the
ego's past is the event-free version's (``WorldConfig.onset_share``; 0 turns them off).

Why: the causal pairs (``world.pairs``) ask a planner about the *onset* of a cause: the cause
has been visible for ``onset_lead_s`` while the ego's history and status are the factual ones.
The world's own scenes almost never hold that state: the expert reacts continuously and up to
2 s early, so by the time a cause is visible the ego status already carries the response. An
onset scene is the pairs' machinery run inside the world, at the world's own event rates; the
expert's rules do not change, only the states it is asked about.

How, per scene of train/val (random streams of their own, so the ordinary scenes are the very
scenes a world with ``onset_share=0`` draws):

1. A coin with probability ``onset_share`` makes the scene an onset scene.
2. Its cause, at the split's natural event rates: the split's latents (``draw_latents`` under
   the knobs) are drawn until one holds an agent-borne cause, and one of the causes it holds is
   taken at random (``CAUSES``: jaywalk -> jaywalker, lead braking, cut-in, crossing traffic, a
   pedestrian crossing at a crosswalk -> crosswalk_pedestrian).
3. Its map correlate, by a second coin (``correlate_probability``): an onset jaywalker comes
   with a crosswalk painted 3-6 m from where it crosses, with probability ``co_occurrence``;
   an onset braking lead comes with a junction 16-30 m ahead at the key frame (the lead brakes
   before it), with probability ``intersection_decel``. In the oracle world
   (``decorrelated=true``) the coin's probability is the correlate's own rate in the world's
   draw (``latents.midblock_crosswalk_share``, ``latents.junction_share``) and the correlate is
   where the map puts it anyway (a mid-block crosswalk where ``build_scene`` draws one, the
   jaywalker at least ``CROSSWALK_CLEARANCE_M`` from it; a junction road with the key frame
   wherever it falls): the correlate is as frequent with the onset as without it, and no
   nearer. Crossing traffic needs its junction and a crosswalk pedestrian its crosswalk
   (physics, not confounding), and a cut-in has no map correlate: no coin for those.
4. The event-free scene: drawn as the pairs draw their base (``pairs.draw_base``: the
   intervention's ``Base``, with the correlate's road), from the split's latents (the oracle's
   under ``decorrelated``), run whole; its key frame is frame 0 (t_k = 2 s), or the anchored
   frame of crossing traffic, the crosswalk pedestrian and a braking lead before a junction.
5. The onset version: the intervention (``world.interventions``) with ``onset_lead_s``; the ego
   replays the event-free ego through the key step and the expert drives from there. Kept when
   no other agent changed and the expert's response (``pairs.expert_response``) is at least
   ``onset_response_floor``; else redrawn, up to ``onset_attempts`` times, and then the scene
   is an ordinary one (``generate`` counts on that being rare: ``onset_stats`` says how rare).
6. Its frames: the onset version's key frames from the key frame on (earlier frames would show
   the cause with a replayed, unreacting ego in their futures). Each carries in its context
   ``onset`` (the cause's name), ``onset_correlate`` (the correlate coin), ``onset_key_frame``
   (k), ``onset_age_s`` (how long the event has run at this frame: ``onset_lead_s`` at frame k)
   and ``onset_response`` (m). Ordinary frames carry none of these keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from causalvad.world.config import SPLITS, TRAIN_SPLITS, WorldConfig
from causalvad.world.frames import build_frames
from causalvad.world.interventions import INTERVENTIONS, JUNCTIONS, Base, Factual, Unplaceable
from causalvad.world.latents import draw_latents, junction_share, midblock_crosswalk_share
from causalvad.world.pairs import Drop, PairsConfig, draw_base, run_intervened
from causalvad.world.roads import LANE_WIDTH
from causalvad.world.simulate import SimulatedScene

ONSET_STREAM = 0x0D5E7  # the 5th SeedSequence word of a scene's onset draws (ordinary draws end at the attempt)
CAUSE_DRAWS = 1000  # latent draws tried for one holding a cause (a cut-in alone has p >= 0.03)
CROSSWALK_NEAR_M = (3.0, 6.0)  # the default world's paint, from the jaywalker's crossing line (m along the route)
CROSSWALK_CLEARANCE_M = 6.0  # the oracle's jaywalker crosses at least this far from any crosswalk
CAUSES = ("jaywalker", "lead_braking", "cut_in", "crossing_traffic", "crosswalk_pedestrian")  # intervention names


def _latent_causes(lat) -> list[str]:
    """The agent-borne causes a scene's latents hold, as intervention names."""
    held = {"jaywalker": lat.jaywalk, "lead_braking": lat.lead_braking, "cut_in": lat.cut_in,
            "crossing_traffic": lat.crossing_traffic, "crosswalk_pedestrian": lat.pedestrians and lat.ped_at_crosswalk}
    return [name for name, on in held.items() if on]


def draw_cause(rng: np.random.Generator, cfg: WorldConfig, split: str) -> str:
    """One onset cause at ``split``'s natural event rates (see the module docstring, step 2)."""
    for _ in range(CAUSE_DRAWS):
        held = _latent_causes(draw_latents(rng, cfg, split, cfg.min_frames))
        if held:
            return held[int(rng.integers(len(held)))]
    raise RuntimeError(f"split {split!r}: no latent draw of {CAUSE_DRAWS} held an agent-borne cause")


def correlate_probability(cfg: WorldConfig, cause: str) -> float:
    """P(the onset of ``cause`` comes with its map correlate); 0 for causes without a coin."""
    oracle = bool(cfg.decorrelated)
    if cause == "jaywalker":
        return midblock_crosswalk_share(cfg) if oracle else float(cfg.co_occurrence)
    if cause == "lead_braking":
        return junction_share(cfg) if oracle else float(cfg.intersection_decel)
    return 0.0


def onset_base(cfg: WorldConfig, cause: str, correlate: bool) -> Base:
    """The event-free scene ``cause``'s onset needs (the intervention's base, with the correlate's road)."""
    base = INTERVENTIONS[cause].base
    if not correlate:
        return base
    if cause == "jaywalker" and cfg.decorrelated:  # the map's own mid-block crosswalk
        return dataclasses.replace(base, force={**base.force, "midblock_crosswalk": True})
    if cause == "lead_braking":  # anchored ahead in the default world; wherever the key frame falls in the oracle
        return dataclasses.replace(base, roads=JUNCTIONS, anchor=None if cfg.decorrelated else "junction")
    return base


def _crossing_s(scene, spec) -> float:
    """Route arclength (m) where an added pedestrian's straight crossing line meets the route."""
    return float(scene.route.project(spec.path.points.mean(axis=0))[0])


def _couple_jaywalker(cfg: WorldConfig, f: Factual, edit, rng: np.random.Generator):
    """The default world paints a crosswalk next to the jaywalker; the oracle keeps it clear of one."""
    s_cross = _crossing_s(edit.scene, edit.added[0])
    if cfg.decorrelated:
        for cw in f.scene.road.crosswalks:
            if abs(float(f.scene.route.project(cw.centre)[0]) - s_cross) < CROSSWALK_CLEARANCE_M:
                raise Unplaceable("on_crosswalk")
        return edit
    offset = rng.uniform(*CROSSWALK_NEAR_M) * (1.0 if rng.random() < 0.5 else -1.0)
    xy, yaw = f.scene.route.pose(s_cross + offset, LANE_WIDTH / 2)
    road = dataclasses.replace(edit.scene.road, elements=list(edit.scene.road.elements), crosswalks=list(edit.scene.road.crosswalks))
    road.add_crosswalk(xy, np.array([np.cos(yaw), np.sin(yaw)]))
    edit.scene = dataclasses.replace(edit.scene, road=road, latents=dataclasses.replace(edit.scene.latents, midblock_crosswalk=True))
    return edit


@dataclass
class OnsetScene:
    """One kept onset scene: its event-free simulation (``factual``) and the onset one (the ego
    replayed from ``factual`` through the key step), key frame ``k`` and the expert's response (m)."""

    cause: str
    correlate: bool
    factual: SimulatedScene
    onset: SimulatedScene
    k: int
    response: float
    sensor_seq: np.random.SeedSequence


def onset_plan(cfg: WorldConfig, split: str, shard: int, scene_no: int):
    """(cause, correlate coin, the scene's onset key) when scene ``scene_no`` of ``split``'s shard
    ``shard`` is drawn as an onset scene, else None (steps 1-3 of the module docstring: latent
    draws only, no simulation)."""
    if cfg.onset_share <= 0.0 or split not in TRAIN_SPLITS:
        return None
    key = [cfg.seed, SPLITS.index(split), shard, scene_no, ONSET_STREAM]
    rng = np.random.default_rng(np.random.SeedSequence(key))
    if not rng.random() < cfg.onset_share:
        return None
    cause = draw_cause(rng, cfg, split)
    return cause, bool(rng.random() < correlate_probability(cfg, cause)), key


def _attempt(cfg: WorldConfig, pcfg: PairsConfig, split: str, cause: str, correlate: bool, seq: np.random.SeedSequence) -> OnsetScene:
    """One attempt at the onset scene (steps 4-5); raises Drop(reason)."""
    base_seq, edit_seq, couple_seq, sensor_seq = seq.spawn(4)
    scene, fact, k, step, _ = draw_base(np.random.default_rng(base_seq), cfg, pcfg, onset_base(cfg, cause, correlate), split, full_length=True)
    factual = Factual(scene, fact, step, np.random.default_rng(edit_seq), cfg.onset_lead_s, pcfg.placement_tries)
    apply = INTERVENTIONS[cause].apply
    if cause == "jaywalker" and correlate:
        def apply(f):
            return _couple_jaywalker(cfg, f, INTERVENTIONS[cause].apply(f), np.random.default_rng(couple_seq))
    onset, response = run_intervened(cfg, factual, apply)
    if response < cfg.onset_response_floor:
        raise Drop("weak_response")
    return OnsetScene(cause, correlate, fact, onset, k, response, sensor_seq)


def build_onset(cfg: WorldConfig, split: str, shard: int, scene_no: int, drops: dict | None = None) -> OnsetScene | None:
    """Scene ``scene_no``'s onset scene, or None: not drawn as one, or no attempt kept (each
    dropped attempt's reason is counted into ``drops``)."""
    plan = onset_plan(cfg, split, shard, scene_no)
    if plan is None:
        return None
    cause, correlate, key = plan
    pcfg = PairsConfig(onset_lead_s=cfg.onset_lead_s, response_floor=cfg.onset_response_floor)
    for attempt in range(cfg.onset_attempts):
        try:
            return _attempt(cfg, pcfg, split, cause, correlate, np.random.SeedSequence(key + [attempt]))
        except Drop as e:
            if drops is not None:
                drops[e.reason] = drops.get(e.reason, 0) + 1
    return None


def onset_frames(cfg: WorldConfig, split: str, shard: int, scene_no: int, name: str, max_frames: int) -> list | None:
    """At most ``max_frames`` frames of scene ``scene_no`` when it is an onset scene (step 6), else None."""
    built = build_onset(cfg, split, shard, scene_no)
    if built is None:
        return None
    k = built.k
    take = min(built.onset.scene.latents.num_frames - k, max_frames)
    frames = build_frames(built.onset, cfg, split, scene_no, name, k + take, cfg.sensors, built.sensor_seq, first_frame=k)
    for sample in frames:
        sample.context.update(onset=built.cause, onset_correlate=built.correlate, onset_key_frame=int(k),
                              onset_age_s=float(cfg.onset_lead_s + 0.5 * (sample.context["frame_index"] - k)),
                              onset_response=float(built.response))
    return frames
