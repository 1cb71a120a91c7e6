"""Write world samples as a nuScenes dataset that the official devkit opens unmodified.

``export_nuscenes(data_dir, split, out_root)`` reads a store split and writes under out_root:

  <version>/*.json        the 13 tables (scene, sample, sample_data, ego_pose, calibrated_sensor,
                          sensor, sample_annotation, instance, category, attribute, visibility,
                          log, map) and splits.json (the devkit's custom split "export")
  samples/CAM_*/*.jpg     key-frame camera images (from DrivingSample.images)
  samples/LIDAR_TOP/*.bin empty point clouds (the devkit needs a LIDAR_TOP key frame per sample)
  maps/<token>.png        a 2x2 semantic-prior placeholder (NuScenes() opens it; VAD never reads it)
  maps/expansion/boston-seaport.json   the vector map (nodes, lines, polygons, layer records)
  can_bus/scene-XXXX_pose.json         one CAN pose message per key frame
  causalvad_tokens.json   {format, split, version, samples: {nuScenes sample token: the store's token}}:
                          how a planner that predicts on the export names its frames to the audit

Choices (fields of ExportConfig):
- Scene names are real nuScenes names so the devkit's predefined splits and the CAN bus API
  accept them: a store split "val" takes names from mini_val / val first, any other split from
  mini_train / train, then from the rest of the version; scenes the CAN bus API blacklists are
  skipped. splits.json also lists every exported scene as the custom split "export" (devkit
  1.2 reads it), which is the split to convert and evaluate an export with.
- All scenes share one map location; scene k's global frame is shifted by a translation so
  that scenes lie ``scene_gap_m`` apart and every coordinate is positive.
- Agent identities: the store keeps none across frames, so they are derived from the agents'
  futures: an instance's prediction for the next key frame (its 0.5 s future position) is
  matched to that frame's boxes of the same class within ``link_tolerance_m`` (Hungarian).
  When an instance leaves the sample (out of range) while its future is still known, "ghost"
  annotations with 0 lidar points are written along that future, so the converter recovers
  the full 6-step future and the devkit's evaluation ignores them (it drops 0-point boxes).
  Real boxes get ``lidar_points_per_box`` points (the world has no point cloud).
- The vector map is rebuilt from the samples' cut polylines (``data.nuscenes_export_map``; the
  store keeps no global map). A caller holding the world's global map can pass ``scene_maps`` instead.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from tqdm import tqdm

from causalvad.atomic import atomic_path
from causalvad.data.nuscenes_export_map import MapWriter, SceneMap, scene_map_from_samples
from causalvad.data.nuscenes_layout import (
    ATTRIBUTES,
    EXPORT_CATEGORY,
    EXPORT_LOCATION,
    LIDAR_CHANNEL,
    OURS_TO_NUSCENES_EGO,
    apply_2d,
    attribute_for,
    class_name,
    ego_to_global_ours,
    make_token,
    matrix_quaternion,
    yaw_quaternion,
)
from causalvad.data.sample import DrivingSample
from causalvad.data.store import open_store
from causalvad.geometry import CAMERAS, FUTURE_STEPS
from causalvad.jsonfile import write_json


TOKEN_MAP = "causalvad_tokens.json"
TOKEN_MAP_FORMAT = "causalvad-nuscenes-tokens/1"


@dataclass
class ExportConfig:
    location: str = EXPORT_LOCATION
    scene_gap_m: float = 500.0  # free space between scenes in the shared map
    scene_margin_m: float = 100.0  # map extent kept around each scene's ego path
    link_tolerance_m: float = 0.25  # max distance between a predicted and an observed agent position
    lidar_points_per_box: int = 1
    ghost_boxes: bool = True
    jpeg_quality: int = 95
    merge_tolerance_m: float = 0.3  # a divider point this close to a known divider is the same line
    base_utime: int = 1_533_000_000_000_000  # microseconds; scene k starts k * 1000 s later


# ----------------------------------------------------------------------------------------------
# Entry points


def export_nuscenes(data_dir, split: str, out_root, version: str = "v1.0-mini", progress: bool = True,
                    scene_maps: Mapping[str, SceneMap] | None = None, cfg: ExportConfig | None = None) -> dict:
    """Export store split ``split`` of ``data_dir`` to a nuScenes root ``out_root``; returns counts."""
    store = open_store(data_dir, split)
    return export_samples(list(store), out_root, version=version, split=split, progress=progress,
                          scene_maps=scene_maps, cfg=cfg)


def export_samples(samples: Sequence[DrivingSample], out_root, version: str = "v1.0-mini", split: str = "train",
                   progress: bool = True, scene_maps: Mapping[str, SceneMap] | None = None,
                   cfg: ExportConfig | None = None) -> dict:
    """Export samples (scenes consecutive, frames in time order, 0.5 s apart) as a nuScenes root."""
    cfg = cfg or ExportConfig()
    out_root = Path(out_root)
    scenes = _group_scenes(samples)
    if not scenes:
        raise ValueError("export_samples: no samples to export")
    names = _scene_names(version, split, len(scenes))
    tables = {k: [] for k in ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor",
                              "sample_annotation", "instance", "log", "map")}
    tables["category"] = [
        {"token": make_token("category", c), "name": c, "description": f"exported class {n}"}
        for n, c in EXPORT_CATEGORY.items()
    ]
    tables["attribute"] = [{"token": make_token("attribute", a), "name": a, "description": a} for a in ATTRIBUTES]
    tables["visibility"] = [
        {"token": str(i + 1), "level": level, "description": f"visibility of whole object is {level}"}
        for i, level in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"))
    ]
    has_images = all(s.images is not None for s in samples)
    channels = ([*CAMERAS] if has_images else []) + [LIDAR_CHANNEL]
    if not has_images:
        warnings.warn("export: the samples carry no camera images; only LIDAR_TOP sample_data is written")
    for ch in channels:
        tables["sensor"].append({"token": make_token("sensor", ch), "channel": ch,
                                 "modality": "lidar" if ch == LIDAR_CHANNEL else "camera"})
    map_writer = MapWriter()
    cursor_x = cfg.scene_gap_m
    counts = {"scenes": 0, "samples": 0, "annotations": 0, "ghost_annotations": 0, "instances": 0, "images": 0}
    iterator = tqdm(list(zip(names, scenes)), desc="export nuScenes", disable=not progress)
    for k, (name, frames) in enumerate(iterator):
        scene_map = scene_maps[frames[0].scene] if scene_maps is not None else scene_map_from_samples(frames, cfg.merge_tolerance_m)
        offset, width = _scene_offset(frames, scene_map, cfg, cursor_x)
        cursor_x += width + cfg.scene_gap_m
        log_token = make_token("log", name)
        tables["log"].append({"token": log_token, "logfile": f"causalvad-{frames[0].scene}", "vehicle": "causalvad-world",
                              "date_captured": "2026-01-01", "location": cfg.location})
        map_writer.add(scene_map, offset)
        _write_scene(tables, name, frames, offset, log_token, channels, cfg, out_root, counts, k)
        counts["scenes"] += 1
    map_token = make_token("map", cfg.location)
    mask_name = f"maps/{map_token}.png"
    tables["map"].append({"token": map_token, "log_tokens": [r["token"] for r in tables["log"]],
                          "category": "semantic_prior", "filename": mask_name})
    _write_png_placeholder(out_root / mask_name)
    map_writer.write(out_root / "maps" / "expansion" / f"{cfg.location}.json", cursor_x)
    for table, records in tables.items():
        write_json(out_root / version / f"{table}.json", records, indent=None)
    write_json(out_root / version / "splits.json", {"export": list(names)}, indent=None)
    tokens = {make_token("sample", name, i): f.token for name, frames in zip(names, scenes) for i, f in enumerate(frames)}
    write_json(out_root / TOKEN_MAP, {"format": TOKEN_MAP_FORMAT, "split": split, "version": version, "samples": tokens},
               indent=1, sort_keys=True)
    counts["scene_names"] = list(names)
    counts["root"] = str(out_root)
    counts["version"] = version
    return counts


# ----------------------------------------------------------------------------------------------
# Scenes, names, offsets


def _group_scenes(samples: Sequence[DrivingSample]) -> list[list[DrivingSample]]:
    scenes: list[list[DrivingSample]] = []
    seen = set()
    for s in samples:
        if scenes and scenes[-1][0].scene == s.scene:
            scenes[-1].append(s)
            continue
        if s.scene in seen:
            raise ValueError(f"export: frames of scene {s.scene!r} are not consecutive (sample {s.token!r})")
        seen.add(s.scene)
        scenes.append([s])
    return scenes


def _scene_names(version: str, split: str, count: int) -> list[str]:
    from nuscenes.utils import splits as nusc_splits  # optional: nuscenes-devkit, the [nuscenes] extra

    blacklist = {161, 162, 163, 164, 165, 166, 167, 168, 170, 171, 172, 173, 174, 175, 176,
                 309, 310, 311, 312, 313, 314}  # the CAN bus API's scenes without CAN data
    if version.endswith("mini"):
        first, second = nusc_splits.mini_train, nusc_splits.mini_val
    elif version.endswith("trainval"):
        first, second = nusc_splits.train, nusc_splits.val
    elif version.endswith("test"):
        first, second = nusc_splits.test, []
    else:
        raise ValueError(f"export: unknown nuScenes version {version!r}; expected v1.0-mini, v1.0-trainval or v1.0-test")
    if split == "val":
        first, second = second, first
    pool = [n for n in list(first) + list(second) if int(n[-4:]) not in blacklist]
    if count > len(pool):
        raise ValueError(f"export: {count} scenes do not fit the {len(pool)} scene names of {version}; "
                         f"export fewer scenes or use version v1.0-trainval")
    return pool[:count]


def _scene_offset(frames, scene_map: SceneMap, cfg: ExportConfig, cursor_x: float) -> tuple[np.ndarray, float]:
    points = [np.array([f.ego_pose[:2] for f in frames])]
    points += [np.asarray(d)[:, :2] for d in scene_map.dividers + scene_map.ped_crossings]
    points += [np.asarray(p.exterior.coords)[:, :2] for p in scene_map.roads + scene_map.lanes]
    allp = np.concatenate(points)
    lo = allp.min(axis=0) - cfg.scene_margin_m
    hi = allp.max(axis=0) + cfg.scene_margin_m
    offset = np.array([cursor_x - lo[0], cfg.scene_gap_m - lo[1]])
    return offset, float(hi[0] - lo[0])


# ----------------------------------------------------------------------------------------------
# Tables of one scene


def _write_scene(tables, name, frames, offset, log_token, channels, cfg: ExportConfig, out_root: Path, counts, k):
    scene_token = make_token("scene", name)
    t0 = frames[0].timestamp
    utimes = [cfg.base_utime + k * 1_000_000_000 + int(round((f.timestamp - t0) * 1e6)) for f in frames]
    sample_tokens = [make_token("sample", name, i) for i in range(len(frames))]
    cs_tokens = {}
    for ch in channels:
        cs_tokens[ch] = make_token("calibrated_sensor", name, ch)
        if ch == LIDAR_CHANNEL:
            # Lidar at the ego origin, turned -90 deg: the lidar frame is our ego frame.
            record = {"translation": [0.0, 0.0, 0.0], "rotation": yaw_quaternion(-math.pi / 2.0), "camera_intrinsic": []}
        else:
            c = CAMERAS.index(ch)
            cam2ego = OURS_TO_NUSCENES_EGO @ np.asarray(frames[0].cam2ego[c], dtype=np.float64)
            record = {"translation": cam2ego[:3, 3].tolist(), "rotation": matrix_quaternion(cam2ego[:3, :3]),
                      "camera_intrinsic": np.asarray(frames[0].intrinsics[c], dtype=np.float64).tolist()}
        tables["calibrated_sensor"].append({"token": cs_tokens[ch], "sensor_token": make_token("sensor", ch), **record})
    poses = []
    for i, f in enumerate(frames):
        pose_token = make_token("ego_pose", name, i)
        translation = [float(f.ego_pose[0] + offset[0]), float(f.ego_pose[1] + offset[1]), 0.0]
        rotation = yaw_quaternion(float(f.ego_pose[2]))
        poses.append((translation, rotation))
        tables["ego_pose"].append({"token": pose_token, "timestamp": utimes[i], "rotation": rotation, "translation": translation})
        tables["sample"].append({"token": sample_tokens[i], "timestamp": utimes[i], "scene_token": scene_token,
                                 "prev": sample_tokens[i - 1] if i > 0 else "",
                                 "next": sample_tokens[i + 1] if i + 1 < len(frames) else ""})
        counts["samples"] += 1
    for ch in channels:
        sd_tokens = [make_token("sample_data", name, ch, i) for i in range(len(frames))]
        for i, f in enumerate(frames):
            if ch == LIDAR_CHANNEL:
                filename = f"samples/{ch}/{name}__{ch}__{utimes[i]}.pcd.bin"
                (out_root / filename).parent.mkdir(parents=True, exist_ok=True)
                (out_root / filename).write_bytes(b"")  # no points: the world has no point cloud
                height = width = 0
                fileformat = "pcd"
            else:
                image = np.asarray(f.images[CAMERAS.index(ch)]).transpose(1, 2, 0)
                filename = f"samples/{ch}/{name}__{ch}__{utimes[i]}.jpg"
                _write_jpeg(out_root / filename, image, cfg.jpeg_quality)
                height, width = int(image.shape[0]), int(image.shape[1])
                fileformat = "jpg"
                counts["images"] += 1
            tables["sample_data"].append({
                "token": sd_tokens[i], "sample_token": sample_tokens[i], "ego_pose_token": make_token("ego_pose", name, i),
                "calibrated_sensor_token": cs_tokens[ch], "timestamp": utimes[i], "fileformat": fileformat,
                "is_key_frame": True, "height": height, "width": width, "filename": filename,
                "prev": sd_tokens[i - 1] if i > 0 else "", "next": sd_tokens[i + 1] if i + 1 < len(frames) else "",
            })
    _write_annotations(tables, name, frames, offset, sample_tokens, cfg, counts)
    tables["scene"].append({"token": scene_token, "log_token": log_token, "nbr_samples": len(frames),
                            "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1],
                            "name": name, "description": f"causalvad world scene {frames[0].scene}"})
    _write_can_bus(out_root / "can_bus" / f"{name}_pose.json", frames, poses, utimes)


def _global_box(frame: DrivingSample, xy, yaw, offset):
    m = ego_to_global_ours(frame.ego_pose)
    g = apply_2d(m, np.asarray(xy, dtype=np.float64)) + offset
    return g, float(yaw) + float(frame.ego_pose[2]) - math.pi / 2.0


def _write_annotations(tables, name, frames, offset, sample_tokens, cfg: ExportConfig, counts):
    """Link agents across frames through their futures and write instances and annotations."""
    from scipy.optimize import linear_sum_assignment  # heavy: scipy

    instances = []  # dict(label, size, z, last=(frame, agent), anns=[records])
    active = []
    for t, f in enumerate(frames):
        real_xy = np.array([_global_box(f, b[:2], b[6], offset)[0] for b in f.boxes]).reshape(-1, 2)
        predictions = []
        for inst in active:
            r, a = inst["last"]
            step = t - r - 1
            src = frames[r]
            if 0 <= step < FUTURE_STEPS and src.agent_future_mask[a, step]:
                xy, yaw = _global_box(src, src.agent_future[a, step], src.agent_future_yaw[a, step], offset)
                predictions.append((inst, xy, yaw))
        matched_real, matched_inst = set(), set()
        if predictions and len(real_xy):
            cost = np.full((len(predictions), len(real_xy)), 1e6)
            for p, (inst, xy, _) in enumerate(predictions):
                for b in range(len(real_xy)):
                    if int(f.labels[b]) == inst["label"]:
                        cost[p, b] = float(np.linalg.norm(real_xy[b] - xy))
            rows, cols = linear_sum_assignment(cost)
            for p, b in zip(rows, cols):
                if cost[p, b] <= cfg.link_tolerance_m:
                    inst = predictions[p][0]
                    _add_annotation(inst, f, b, t, sample_tokens, offset, cfg, ghost=None)
                    inst["last"] = (t, b)
                    matched_real.add(b)
                    matched_inst.add(id(inst))
        still_active = []
        for inst, xy, yaw in predictions:
            if id(inst) in matched_inst:
                still_active.append(inst)
            elif cfg.ghost_boxes:
                _add_annotation(inst, f, None, t, sample_tokens, offset, cfg, ghost=(xy, yaw))
                still_active.append(inst)
        for b in range(len(f.boxes)):
            if b in matched_real:
                continue
            inst = {"label": int(f.labels[b]), "size": f.boxes[b, 3:6].astype(float).tolist(),
                    "z": float(f.boxes[b, 2]), "last": (t, b), "anns": []}
            _add_annotation(inst, f, b, t, sample_tokens, offset, cfg, ghost=None)
            instances.append(inst)
            still_active.append(inst)
        active = still_active
    for n, inst in enumerate(instances):
        token = make_token("instance", name, n)
        anns = inst["anns"]
        for j, ann in enumerate(anns):
            ann["token"] = make_token("sample_annotation", name, n, j)
        for j, ann in enumerate(anns):
            ann["instance_token"] = token
            ann["prev"] = anns[j - 1]["token"] if j > 0 else ""
            ann["next"] = anns[j + 1]["token"] if j + 1 < len(anns) else ""
            tables["sample_annotation"].append(ann)
            counts["annotations"] += 1
            counts["ghost_annotations"] += int(ann["num_lidar_pts"] == 0)
        tables["instance"].append({
            "token": token, "category_token": make_token("category", EXPORT_CATEGORY[class_name(inst["label"])]),
            "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"], "last_annotation_token": anns[-1]["token"],
        })
        counts["instances"] += 1


def _add_annotation(inst, frame: DrivingSample, b, t, sample_tokens, offset, cfg: ExportConfig, ghost):
    cls = class_name(inst["label"])
    if ghost is None:
        xy, yaw = _global_box(frame, frame.boxes[b, :2], frame.boxes[b, 6], offset)
        z, size = float(frame.boxes[b, 2]), frame.boxes[b, 3:6].astype(float).tolist()
        speed = float(np.linalg.norm(frame.velocities[b]))
        attribute = attribute_for(cls, speed)
        inst["attribute"] = attribute
        points, visibility = cfg.lidar_points_per_box, "4"
    else:
        xy, yaw = ghost
        z, size, attribute = inst["z"], inst["size"], inst.get("attribute", "")
        points, visibility = 0, "1"
    inst["anns"].append({
        "sample_token": sample_tokens[t], "visibility_token": visibility,
        "attribute_tokens": [make_token("attribute", attribute)] if attribute else [],
        "translation": [float(xy[0]), float(xy[1]), z], "size": size, "rotation": yaw_quaternion(yaw),
        "num_lidar_pts": points, "num_radar_pts": 0,
    })


def _write_can_bus(path: Path, frames, poses, utimes):
    """One CAN 'pose' message per key frame (keys sorted like the real files; the converter takes
    the last message at or before a sample). accel, rotation_rate and vel are the samples'
    can_bus[7:16] as they are (nuScenes' ego frame)."""
    messages = []
    for f, (translation, rotation), utime in zip(frames, poses, utimes):
        cb = np.asarray(f.can_bus, dtype=np.float64)
        messages.append({"accel": cb[7:10].tolist(), "orientation": list(rotation), "pos": list(translation),
                         "rotation_rate": cb[10:13].tolist(), "utime": utime, "vel": cb[13:16].tolist()})
    write_json(path, messages, indent=None, sort_keys=True)


def _write_jpeg(path: Path, image: np.ndarray, quality: int):
    from PIL import Image  # heavy: Pillow

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(tmp, format="JPEG", quality=quality, subsampling=0)  # 4:4:4: small images keep their colours


def _write_png_placeholder(path: Path):
    from PIL import Image  # heavy: Pillow

    with atomic_path(path) as tmp:
        Image.fromarray(np.zeros((2, 2), dtype=np.uint8)).save(tmp, format="PNG")
