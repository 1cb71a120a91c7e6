"""The numbers that show each confounder, per split of a generated world store.

``world_stats(root)`` reads only the small arrays of each shard (command, ego status and
future, scene, context), never the sensors. Rates are shares of key frames unless marked
"scene-level" (each scene counted once, from its drawn latents); a conditional rate with
nothing to condition on is None.

  samples, scenes
  straight / left / right: share of each command                          (straight bias)
  p_decel_given_intersection, p_decel_given_no_intersection                (intersection -> decelerate)
  p_decel_straight_given_intersection, p_decel_straight_given_no_intersection: the same over
    straight-command frames of scenes whose route goes straight (turning itself slows the
    expert down, also before the turn enters the 3 s future)
  p_brake_event_given_intersection, p_brake_event_given_no_intersection: share of frames with
    a braking lead or crossing traffic (the events intersection_decel places)
  p_ped_given_crosswalk, p_ped_given_no_crosswalk: frame-level (a pedestrian in range given a
    crossing in range)                                                     (co-occurrence)
  scene_p_ped_given_crosswalk, scene_p_ped_given_no_crosswalk: scene-level
  p_cones_given_barriers, p_cones_given_no_barriers: frame-level
  scene_p_cones_given_barriers, scene_p_cones_given_no_barriers: scene-level
  cut_in_rate, jaywalk_rate, lead_braking_rate, crossing_traffic_rate, construction_rate
  decel_rate: share of decelerating frames
  p_agent_cause_given_decel: share of decelerating frames with an agent cause present (a braking
    lead, a cut-in, a jaywalker, a crossing pedestrian or crossing traffic): what agents could
    explain of the braking
  mean_abs_speed_change (m/s): mean |speed(t+3 s) - speed(t)|               (ego inertia)
  p_speed_change_midblock: share of frames on straight routes of straight or curved roads
    whose speed changes by more than 1 m/s within the 3 s future           (ego inertia)
  cv_error_3s (m): mean distance at 3 s between the expert and a constant-velocity
    extrapolation of its ego status                                        (ego inertia)

Marginals, to hold two worlds side by side (``format_world_stats_compare``: the oracle world
must match the default here while its conditionals above stop differing):

  intersection_rate, crosswalk_rate, pedestrian_rate, barriers_rate, cones_rate: share of
    frames with one in range
  scene_junction_rate, scene_crosswalk_rate, scene_brake_event_rate (lead braking or crossing
    traffic drawn), scene_lead_braking_rate, scene_crossing_traffic_rate,
    scene_pedestrians_rate, scene_barriers_rate, scene_cones_rate, scene_cut_in_rate: scene-level
  scene_p_brake_event_given_junction, scene_p_brake_event_given_no_junction: scene-level
  boxes_per_frame, boxes_<class>: mean number of boxes in range per frame, in all and per class

Exposure and onsets (``causalvad.world.exposure``, thresholds in its ``ExposureConfig``): per
cause and per map-borne correlate without its cause, the frames where it is present, where the
expert brakes with it and where the ego is not yet braking then (onsets); and the totals.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from causalvad.data.store import StoreError, list_splits, open_store
from causalvad.geometry import DETECTION_CLASSES
from causalvad.world.config import SPLITS
from causalvad.world.exposure import EXPOSURE_ROWS, ExposureConfig, exposure_stats

ROWS = (
    ("samples", "{:.0f}"), ("scenes", "{:.0f}"), ("straight", "{:.3f}"), ("left", "{:.3f}"), ("right", "{:.3f}"),
    ("p_decel_given_intersection", "{:.3f}"), ("p_decel_given_no_intersection", "{:.3f}"),
    ("p_decel_straight_given_intersection", "{:.3f}"), ("p_decel_straight_given_no_intersection", "{:.3f}"),
    ("p_brake_event_given_intersection", "{:.3f}"), ("p_brake_event_given_no_intersection", "{:.3f}"),
    ("p_ped_given_crosswalk", "{:.3f}"), ("p_ped_given_no_crosswalk", "{:.3f}"),
    ("scene_p_ped_given_crosswalk", "{:.3f}"), ("scene_p_ped_given_no_crosswalk", "{:.3f}"),
    ("p_cones_given_barriers", "{:.3f}"), ("p_cones_given_no_barriers", "{:.3f}"),
    ("scene_p_cones_given_barriers", "{:.3f}"), ("scene_p_cones_given_no_barriers", "{:.3f}"),
    ("cut_in_rate", "{:.3f}"), ("jaywalk_rate", "{:.3f}"), ("lead_braking_rate", "{:.3f}"),
    ("crossing_traffic_rate", "{:.3f}"), ("construction_rate", "{:.3f}"), ("decel_rate", "{:.3f}"),
    ("p_agent_cause_given_decel", "{:.3f}"),
    ("mean_abs_speed_change", "{:.3f}"), ("p_speed_change_midblock", "{:.3f}"), ("cv_error_3s", "{:.3f}"),
    ("intersection_rate", "{:.3f}"), ("crosswalk_rate", "{:.3f}"), ("pedestrian_rate", "{:.3f}"),
    ("barriers_rate", "{:.3f}"), ("cones_rate", "{:.3f}"),
    ("scene_junction_rate", "{:.3f}"), ("scene_crosswalk_rate", "{:.3f}"), ("scene_brake_event_rate", "{:.3f}"),
    ("scene_lead_braking_rate", "{:.3f}"), ("scene_crossing_traffic_rate", "{:.3f}"),
    ("scene_pedestrians_rate", "{:.3f}"), ("scene_barriers_rate", "{:.3f}"), ("scene_cones_rate", "{:.3f}"),
    ("scene_cut_in_rate", "{:.3f}"),
    ("scene_p_brake_event_given_junction", "{:.3f}"), ("scene_p_brake_event_given_no_junction", "{:.3f}"),
    ("boxes_per_frame", "{:.2f}"),
) + tuple((f"boxes_{name}", "{:.2f}") for name in DETECTION_CLASSES) + EXPOSURE_ROWS


def _read_split(root: Path, split: str) -> dict:
    store = open_store(root, split)
    manifest = store.manifest
    commands, futures, status, contexts, scenes, labels, boxes, velocities, counts = [], [], [], [], [], [], [], [], []
    for index in range(manifest["num_shards"]):
        path = root / split / manifest["shards"][str(index)]["file"]
        try:
            with np.load(path, allow_pickle=False) as npz:
                commands.append(npz["command"])
                futures.append(npz["ego_future"])
                status.append(npz["ego_status"])
                contexts += [json.loads(str(c)) for c in npz["context"]]
                scenes += [str(x) for x in npz["scene"]]
                labels.append(npz["labels"])
                boxes.append(npz["boxes"])
                velocities.append(npz["velocities"])
                counts.append(npz["n_boxes"])
        except (KeyError, ValueError, OSError) as e:
            raise StoreError(f"shard {path} cannot be read for world statistics: {e}") from None
    return {"command": np.concatenate(commands), "ego_future": np.concatenate(futures),
            "ego_status": np.concatenate(status), "context": contexts, "scene": scenes,
            "labels": np.concatenate(labels), "boxes": np.concatenate(boxes), "velocities": np.concatenate(velocities),
            "n_boxes": np.concatenate(counts)}


def _rate(values: np.ndarray, given: np.ndarray | None = None):
    if given is not None:
        values = values[given]
    return float(values.mean()) if len(values) else None


AGENT_CAUSES = ("lead_braking", "cut_in", "jaywalk", "crossing_pedestrian", "crossing_traffic")  # frame context flags


def split_stats(data: dict, exposure: ExposureConfig | None = None) -> dict:
    """Statistics of one split from its arrays (see the module docstring); ``exposure``: the
    onset thresholds (default ``ExposureConfig()``)."""
    ctx = data["context"]
    if not ctx:
        return {"samples": 0}

    def flag(key):
        return np.array([bool(c.get(key, False)) for c in ctx])

    command = data["command"]
    decel, inter = flag("decelerating"), flag("intersection")
    cause = {key: flag(key) for key in AGENT_CAUSES}
    ped, cw = flag("pedestrian"), flag("crosswalk")
    cones, barriers = flag("cones"), flag("barriers")
    speed_change = np.array([float(c.get("speed_change", 0.0)) for c in ctx])
    straight = command == 2
    brake_event = cause["lead_braking"] | cause["crossing_traffic"]
    # The scene's route goes straight (turning itself slows the expert down, also in frames
    # whose 3 s future does not reach the turn yet).
    route_straight = np.array([c.get("maneuver", "straight") == "straight" for c in ctx]) & straight
    midblock = route_straight & ~inter & np.array([c.get("road_type") in ("straight", "curve") for c in ctx])
    speed_changed = (np.abs(speed_change) > 1.0) | (np.array([float(c.get("speed", 0.0)) - float(c.get("min_future_speed", 0.0)) for c in ctx]) > 1.0)
    # Scene-level latents: one entry per scene (its first frame).
    scenes = data.get("scene") or [str(i) for i in range(len(ctx))]
    first = {}
    for i, name in enumerate(scenes):
        first.setdefault(name, i)
    scene_ctx = [ctx[i] for i in first.values()]

    def scene_flag(key):
        return np.array([bool(c.get(key, False)) for c in scene_ctx])

    s_ped, s_cw = scene_flag("scene_pedestrians"), scene_flag("scene_crosswalk")
    s_cones, s_barriers = scene_flag("scene_cones"), scene_flag("scene_barriers")
    s_junction = np.array([c.get("road_type") in ("intersection", "t_junction") for c in scene_ctx])
    s_event = scene_flag("scene_lead_braking") | scene_flag("scene_crossing_traffic")
    labels = data.get("labels")
    counts = np.bincount(labels, minlength=len(DETECTION_CLASSES)) / len(ctx) if labels is not None else None
    cv = data["ego_status"][:, 0:2] * 3.0
    cv_error = np.linalg.norm(data["ego_future"][:, -1] - cv, axis=1)
    return {
        "samples": len(ctx),
        "scenes": len(set(data.get("scene", []))) or None,
        "straight": _rate(command == 2), "left": _rate(command == 1), "right": _rate(command == 0),
        "p_decel_given_intersection": _rate(decel, inter), "p_decel_given_no_intersection": _rate(decel, ~inter),
        "p_decel_straight_given_intersection": _rate(decel, inter & route_straight),
        "p_decel_straight_given_no_intersection": _rate(decel, ~inter & route_straight),
        "p_brake_event_given_intersection": _rate(brake_event, inter),
        "p_brake_event_given_no_intersection": _rate(brake_event, ~inter),
        "p_ped_given_crosswalk": _rate(ped, cw), "p_ped_given_no_crosswalk": _rate(ped, ~cw),
        "scene_p_ped_given_crosswalk": _rate(s_ped, s_cw), "scene_p_ped_given_no_crosswalk": _rate(s_ped, ~s_cw),
        "p_cones_given_barriers": _rate(cones, barriers), "p_cones_given_no_barriers": _rate(cones, ~barriers),
        "scene_p_cones_given_barriers": _rate(s_cones, s_barriers), "scene_p_cones_given_no_barriers": _rate(s_cones, ~s_barriers),
        "cut_in_rate": _rate(cause["cut_in"]), "jaywalk_rate": _rate(cause["jaywalk"]),
        "lead_braking_rate": _rate(cause["lead_braking"]), "crossing_traffic_rate": _rate(cause["crossing_traffic"]),
        "construction_rate": _rate(flag("construction")), "decel_rate": _rate(decel),
        "p_agent_cause_given_decel": _rate(np.logical_or.reduce(list(cause.values())), decel),
        "mean_abs_speed_change": float(np.abs(speed_change).mean()),
        "p_speed_change_midblock": _rate(speed_changed, midblock), "cv_error_3s": float(cv_error.mean()),
        "intersection_rate": _rate(inter), "crosswalk_rate": _rate(cw), "pedestrian_rate": _rate(ped),
        "barriers_rate": _rate(barriers), "cones_rate": _rate(cones),
        "scene_junction_rate": _rate(s_junction), "scene_crosswalk_rate": _rate(s_cw), "scene_brake_event_rate": _rate(s_event),
        "scene_lead_braking_rate": _rate(scene_flag("scene_lead_braking")),
        "scene_crossing_traffic_rate": _rate(scene_flag("scene_crossing_traffic")),
        "scene_pedestrians_rate": _rate(s_ped), "scene_barriers_rate": _rate(s_barriers), "scene_cones_rate": _rate(s_cones),
        "scene_cut_in_rate": _rate(scene_flag("scene_cut_in")),
        "scene_p_brake_event_given_junction": _rate(s_event, s_junction),
        "scene_p_brake_event_given_no_junction": _rate(s_event, ~s_junction),
        **({} if counts is None else {"boxes_per_frame": float(counts.sum()),
                                      **{f"boxes_{name}": float(counts[i]) for i, name in enumerate(DETECTION_CLASSES)}}),
        **exposure_stats(data, exposure),
    }


def world_stats(root, exposure: ExposureConfig | None = None) -> dict:
    """{split: statistics} for every split present in the store at ``root`` (in SPLITS order);
    ``exposure``: the onset thresholds (default ``ExposureConfig()``)."""
    root = Path(root)
    present = list_splits(root)
    if not present:
        raise StoreError(f"{root} holds no store split (run `causalvad generate --out {root}`)")
    order = [s for s in SPLITS if s in present] + [s for s in present if s not in SPLITS]
    return {split: split_stats(_read_split(root, split), exposure) for split in order}


def format_world_stats(stats: dict) -> str:
    """A table: one row per statistic, one column per split."""
    return _table({split: stats[split] for split in stats})


def _table(columns: dict) -> str:
    """One row per statistic of ROWS, one column per entry of ``columns`` ({header: stats})."""
    headers = list(columns)
    width = max(len(name) for name, _ in ROWS) + 2
    cols = [max(10, len(h) + 2) for h in headers]
    lines = ["statistic".ljust(width) + "".join(h.rjust(c) for h, c in zip(headers, cols))]
    for name, fmt in ROWS:
        cells = []
        for header, c in zip(headers, cols):
            value = columns[header].get(name)
            cells.append(("-" if value is None else fmt.format(value)).rjust(c))
        lines.append(name.ljust(width) + "".join(cells))
    return "\n".join(lines)


def compare_world_stats(root_a, root_b, exposure: ExposureConfig | None = None) -> dict:
    """Both stores' statistics over the splits they share (in SPLITS order).

    Returns {"a": {"root": str, "stats": {split: ...}}, "b": {...}, "splits": [shared splits]}.
    Raises StoreError when a root holds no split or the two share none.
    """
    stats_a, stats_b = world_stats(root_a, exposure), world_stats(root_b, exposure)
    shared = [split for split in stats_a if split in stats_b]
    if not shared:
        raise StoreError(f"{root_a} (splits {', '.join(stats_a)}) and {root_b} (splits {', '.join(stats_b)}) share no split to compare")
    return {"a": {"root": str(root_a), "stats": {s: stats_a[s] for s in shared}},
            "b": {"root": str(root_b), "stats": {s: stats_b[s] for s in shared}}, "splits": shared}


def format_world_stats_compare(compared: dict) -> str:
    """Two worlds side by side: columns "A train", "B train", "A val", "B val", ... (A and B
    named on the first two lines), rows as in ``format_world_stats``."""
    columns = {}
    for split in compared["splits"]:
        columns[f"A {split}"] = compared["a"]["stats"][split]
        columns[f"B {split}"] = compared["b"]["stats"][split]
    return f"A = {compared['a']['root']}\nB = {compared['b']['root']}\n" + _table(columns)
