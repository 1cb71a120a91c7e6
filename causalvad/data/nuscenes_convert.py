"""Build the project's store from a nuScenes root with the official devkit, as VAD's converter does.

``convert_nuscenes(dataroot, version, out_dir, split)`` opens the root with ``NuScenes``,
``NuScenesMap`` and ``NuScenesCanBus`` and writes one store split of ``DrivingSample`` (one
shard per ``ConvertConfig.scenes_per_shard`` scenes). Conventions, as VAD's converter:

- Frame: the current key frame's LIDAR_TOP frame (x right, y forward) is the ego frame; ego
  positions (history and future) are LIDAR_TOP origins of the neighbouring key frames.
  ``ego_pose`` = lidar x, y in the global frame and the heading yaw (lidar yaw + pi/2).
- Boxes: the devkit's detection classes (category_to_detection_name; other categories are
  dropped), boxes with no lidar or radar point dropped (VAD's valid_flag), then only boxes whose
  centre lies inside the perception range (mmdet3d's BEV range filter). Velocities from the
  devkit's box_velocity (centred difference of global positions), rotated into the frame; NaN
  (a lone annotation) becomes 0.
- Agent futures: the annotation chain (``next``) for 6 key frames; a step is valid only when
  its annotation is on the matching later sample (nuScenes may skip frames; VAD does not check).
- Ego history (4 steps): missing steps at a scene start are extrapolated backwards at constant
  velocity from the oldest known steps (VAD pads the same way); ego future (6 steps) with mask.
- Command: ``causalvad.geometry.command_from_future`` on the ego future.
- CAN bus (18,), BEVFormer's final form: [0:3] ego2global translation minus the previous key
  frame's (0 at a scene start), [3:7] ego2global rotation (w,x,y,z), [7:10] accel,
  [10:13] rotation_rate, [13:16] vel of the last CAN ``pose`` message at or before the sample
  (VAD takes these three from the message after it, a known slip), [16] ego yaw in [0, 2pi),
  [17] yaw change since the previous key frame in degrees (0 at a scene start).
  ``ego_status`` = (vx, vy) of that vel and (ax, ay) of that accel turned into our frame,
  and the z rotation rate.
- Map: VAD's VectorizedLocalMap (``data.nuscenes_map``), the patch shrunk by ``contour_margin_m``
  (0.2 m) for ped crossings and the boundary.
- Cameras: the 6 key-frame JPEGs in nuScenes order; ``images="copy"`` decodes them into the
  store (resized to ``image_size`` if set, intrinsics scaled alike); ``images="lazy"`` stores a
  (6,3,0,0) placeholder and an index of JPEG paths (``images.json`` beside the split), read by
  ``open_lazy_store``. cam2ego is camera-to-lidar (our ego frame).
- Scenes whose CAN bus data is missing are skipped with a warning and counted.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from causalvad.config import to_dict
from causalvad.data.lazy_images import LAZY_IMAGE_INDEX, LazyImageStore, load_image
from causalvad.data.nuscenes_layout import (
    LIDAR_CHANNEL,
    NuScenesDataError,
    quaternion_yaw,
    require_path,
    rotation_matrix,
    transform,
)
from causalvad.data.nuscenes_map import MapIndex, map_elements
from causalvad.data.nuscenes_tables import check_tables
from causalvad.data.sample import DrivingSample
from causalvad.data.store import Store, StoreWriter
from causalvad.geometry import (
    CAMERAS,
    DETECTION_CLASSES,
    FUTURE_STEPS,
    HISTORY_STEPS,
    X_MAX,
    X_MIN,
    Y_MAX,
    Y_MIN,
    command_from_future,
)
from causalvad.jsonfile import write_json

IMAGE_INDEX = LAZY_IMAGE_INDEX


@dataclass
class ConvertConfig:
    images: str = "lazy"  # "lazy": paths only (the default), "copy": decoded into the store
    image_size: tuple = ()  # (H, W) to resize camera images to; () keeps the files' size
    contour_margin_m: float = 0.2  # VAD shrinks the patch by this before cutting outlines
    filter_empty_boxes: bool = True  # VAD's valid_flag: drop boxes with no lidar/radar point
    scenes_per_shard: int = 8


# ----------------------------------------------------------------------------------------------
# Entry point


def convert_nuscenes(dataroot, version: str, out_dir, split: str = "train", progress: bool = True,
                     images: str | None = None, cfg: ConvertConfig | None = None) -> dict:
    """Convert the scenes of devkit split ``split`` into store split ``split`` under ``out_dir``.

    ``split`` is a devkit split name (train, val, mini_train, mini_val, ...) or a custom split
    of ``<dataroot>/<version>/splits.json`` (an export's is "export"). ``images`` ("lazy" or
    "copy") overrides ``cfg.images``. Returns counts."""
    cfg = cfg or ConvertConfig()
    if images is not None:
        cfg = dataclasses.replace(cfg, images=images)
    if cfg.images not in ("copy", "lazy"):
        raise ValueError(f"convert_nuscenes: images must be 'copy' or 'lazy', got {cfg.images!r}")
    nusc, maps, can_bus = open_nuscenes(dataroot, version)
    from nuscenes.utils.splits import get_scenes_of_split  # optional: nuscenes-devkit, the [nuscenes] extra

    try:
        names = set(get_scenes_of_split(split, nusc))
    except ValueError as e:
        raise ValueError(f"convert_nuscenes: unknown split {split!r} for {dataroot}/{version}: {e}") from None
    scenes = [s for s in nusc.scene if s["name"] in names]
    if not scenes:
        raise ValueError(f"convert_nuscenes: split {split!r} has no scenes in {dataroot}/{version} "
                         f"(mini_* splits need v1.0-mini, train/val need v1.0-trainval; an export's split is 'export')")
    usable, skipped, reason = [], [], ""
    for scene in scenes:
        try:
            can_bus.get_messages(scene["name"], "pose", print_warnings=False)
            usable.append(scene)
        except Exception as e:  # the API raises a bare Exception for blacklisted scenes, OSError if absent
            skipped.append(scene["name"])
            reason = reason or f" (first: {e})"
    if skipped:
        warnings.warn(f"convert_nuscenes: skipped {len(skipped)} scene(s) without CAN bus data: {', '.join(skipped)}{reason}")
    if not usable:
        raise NuScenesDataError(f"convert_nuscenes: none of the {len(scenes)} scenes of split {split!r} has CAN bus data "
                                f"in {Path(dataroot) / 'can_bus'}; download the CAN bus expansion from https://www.nuscenes.org/download")
    if cfg.images == "lazy":
        _check_images_exist(nusc, usable, Path(dataroot))
    chunks = [usable[i:i + cfg.scenes_per_shard] for i in range(0, len(usable), cfg.scenes_per_shard)]
    meta = {"source": "nuscenes", "dataroot": str(Path(dataroot).resolve()), "version": version, "split": split,
            "convert_config": to_dict(cfg), "skipped_scenes_without_can_bus": skipped}
    writer = StoreWriter(out_dir, split, meta, num_shards=max(1, len(chunks)))
    image_index: dict[str, list[str]] = {}
    counts = {"scenes": 0, "samples": 0, "boxes": 0, "map_elements": 0, "skipped_scenes_without_can_bus": len(skipped),
              "resumed_shards": 0}
    bar = tqdm(total=sum(s["nbr_samples"] for s in usable), desc=f"convert {split}", disable=not progress)
    for shard, chunk in enumerate(chunks):
        if writer.has_shard(shard):  # resume: a finished shard is kept, only its image paths are indexed
            for scene in chunk:
                for token, paths in _scene_image_paths(nusc, scene):
                    image_index[token] = paths
                    bar.update(1)
                counts["scenes"] += 1
            counts["resumed_shards"] += 1
            continue
        samples = []
        for scene in chunk:
            for sample, paths in _convert_scene(nusc, maps, can_bus, scene, cfg):
                samples.append(sample.validate("converted sample"))
                image_index[sample.token] = paths
                counts["samples"] += 1
                counts["boxes"] += len(sample.boxes)
                counts["map_elements"] += len(sample.map_polylines)
                bar.update(1)
            counts["scenes"] += 1
        writer.write_shard(shard, samples)
    bar.close()
    counts["samples"] = writer.finish()["num_samples"]
    if cfg.images == "lazy":
        index = {"dataroot": str(Path(dataroot).resolve()), "image_size": list(cfg.image_size), "paths": image_index}
        write_json(Path(out_dir) / split / IMAGE_INDEX, index, indent=None)
    counts["manifest"] = str(Path(out_dir) / split / "manifest.json")
    return counts


def open_nuscenes(dataroot, version: str):
    """(NuScenes, {location: MapIndex of its NuScenesMap}, NuScenesCanBus); clear errors for missing parts."""
    from nuscenes.can_bus.can_bus_api import NuScenesCanBus  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.map_expansion.map_api import NuScenesMap  # optional: nuscenes-devkit, the [nuscenes] extra
    from nuscenes.nuscenes import NuScenes  # optional: nuscenes-devkit, the [nuscenes] extra

    root = Path(dataroot)
    require_path(root, "nuScenes dataroot", root, version)
    require_path(root / version, f"nuScenes version folder {version!r}", root, version)
    require_path(root / "can_bus", "nuScenes CAN bus expansion folder", root, version)
    for table in ("scene", "sample", "sample_data", "sample_annotation", "log", "map"):
        require_path(root / version / f"{table}.json", f"nuScenes table {table}.json", root, version)
    check_tables(root, version)
    nusc = NuScenes(version=version, dataroot=str(root), verbose=False)
    maps = {}
    for location in sorted({log["location"] for log in nusc.log}):
        require_path(root / "maps" / "expansion" / f"{location}.json", f"nuScenes map expansion for {location!r}", root, version)
        maps[location] = MapIndex(NuScenesMap(dataroot=str(root), map_name=location))
    return nusc, maps, NuScenesCanBus(dataroot=str(root))


# ----------------------------------------------------------------------------------------------
# One scene


def _scene_image_paths(nusc, scene):
    """Yield (sample token, [6 camera JPEG paths]) for each key frame of ``scene``."""
    token = scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        yield token, [_image_path(nusc, sample["data"][ch]) for ch in CAMERAS]
        token = sample["next"]


def _check_images_exist(nusc, scenes, dataroot: Path) -> None:
    """images='lazy' stores paths only: a missing camera JPEG is refused here, before anything is
    written, rather than when a model first reads the frame."""
    missing, first = 0, []
    for scene in scenes:
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            for channel in CAMERAS:
                if channel in sample["data"] and not Path(_image_path(nusc, sample["data"][channel])).is_file():
                    missing += 1
                    if len(first) < 3:
                        filename = nusc.get("sample_data", sample["data"][channel])["filename"]
                        first.append(f"{dataroot / filename} (scene {scene['name']}, sample {token}, {channel})")
            token = sample["next"]
    if missing:
        raise NuScenesDataError(f"convert_nuscenes: {missing} camera JPEG(s) named in sample_data.json are missing, "
                                f"first: {'; '.join(first)}; download the camera key frames (the 'samples' folder) "
                                "into the dataroot, or drop the scenes that lack them")


def _lidar_to_global(nusc, sample) -> np.ndarray:
    sd = nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    return transform(pose["rotation"], pose["translation"]) @ transform(cs["rotation"], cs["translation"])


def _ego_to_global(nusc, sample) -> dict:
    sd = nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
    return nusc.get("ego_pose", sd["ego_pose_token"])


def _convert_scene(nusc, maps, can_bus, scene, cfg: ConvertConfig):
    """Yield (DrivingSample, [6 image paths]) for each key frame of ``scene``."""
    location = nusc.get("log", scene["log_token"])["location"]
    map_index = maps[location]
    pose_messages = can_bus.get_messages(scene["name"], "pose", print_warnings=False)
    message_utimes = np.array([m["utime"] for m in pose_messages])
    samples = []
    token = scene["first_sample_token"]
    while token:
        samples.append(nusc.get("sample", token))
        token = samples[-1]["next"]
    l2g = [_lidar_to_global(nusc, s) for s in samples]
    ego_poses = [_ego_to_global(nusc, s) for s in samples]
    sample_index = {s["token"]: i for i, s in enumerate(samples)}
    t0 = samples[0]["timestamp"]
    for i, sample in enumerate(samples):
        g2l = np.linalg.inv(l2g[i])
        history = _ego_positions(l2g, g2l, i, range(i - HISTORY_STEPS, i))
        future = _ego_positions(l2g, g2l, i, range(i + 1, i + 1 + FUTURE_STEPS))
        history = _extrapolate_history(history, future[0])
        future_mask = np.array([i + 1 + k < len(samples) for k in range(FUTURE_STEPS)])
        future = np.where(future_mask[:, None], np.nan_to_num(future), 0.0)
        can, status = _can_bus(ego_poses, i, pose_messages, message_utimes, sample["timestamp"])
        boxes, velocities, labels, fut, fut_yaw, fut_mask = _objects(nusc, sample, samples, sample_index, i, g2l, cfg)
        polylines, map_labels = map_elements(map_index, l2g[i], cfg.contour_margin_m)
        images, intrinsics, cam2ego, paths = _cameras(nusc, sample, np.linalg.inv(_lidar_to_ego(nusc, sample)), cfg)
        yield DrivingSample(
            token=sample["token"], scene=scene["name"], timestamp=(sample["timestamp"] - t0) * 1e-6,
            ego_pose=np.array([l2g[i][0, 3], l2g[i][1, 3], math.atan2(l2g[i][1, 0], l2g[i][0, 0]) + math.pi / 2.0]),
            ego_history=history, ego_future=future, ego_future_mask=future_mask, ego_status=status, can_bus=can,
            command=command_from_future(future, future_mask),
            boxes=boxes, velocities=velocities, labels=labels,
            agent_future=fut, agent_future_yaw=fut_yaw, agent_future_mask=fut_mask,
            map_polylines=polylines, map_labels=map_labels,
            images=images, intrinsics=intrinsics, cam2ego=cam2ego, context={},
        ), paths


def _lidar_to_ego(nusc, sample) -> np.ndarray:
    sd = nusc.get("sample_data", sample["data"][LIDAR_CHANNEL])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    return transform(cs["rotation"], cs["translation"])


def _ego_positions(l2g, g2l, i, indices) -> np.ndarray:
    """(len(indices), 2) lidar origins of key frames ``indices`` in frame i (NaN where missing)."""
    out = np.full((len(indices), 2), np.nan)
    for k, j in enumerate(indices):
        if 0 <= j < len(l2g):
            out[k] = (g2l @ l2g[j][:, 3])[:2]
    return out


def _extrapolate_history(history: np.ndarray, next_position: np.ndarray) -> np.ndarray:
    """Fill missing (NaN) oldest history steps at constant velocity: the step between the two
    oldest known positions (t=0 is the origin); at a scene's first frame the step to the next
    key frame (0 if the scene has a single frame)."""
    track = np.concatenate([history, np.zeros((1, 2))])  # t=0 is the origin
    known = np.flatnonzero(~np.isnan(track[:, 0]))
    first = known[0]
    if first + 1 < len(track):
        step = track[first + 1] - track[first]
    else:
        step = np.nan_to_num(np.asarray(next_position, dtype=np.float64))
    for k in range(first - 1, -1, -1):
        track[k] = track[k + 1] - step
    return track[:-1]


def _can_bus(ego_poses, i, messages, utimes, timestamp):
    """The 18-d CAN bus vector and the 5-d ego status of key frame i (see the module doc)."""
    at = int(np.searchsorted(utimes, timestamp, side="right")) - 1
    message = messages[max(at, 0)]
    pose = ego_poses[i]
    can = np.zeros(18)
    translation = np.asarray(pose["translation"], dtype=np.float64)
    yaw = quaternion_yaw(pose["rotation"])
    if i > 0:
        can[0:3] = translation - np.asarray(ego_poses[i - 1]["translation"], dtype=np.float64)
        can[17] = math.degrees(((yaw - quaternion_yaw(ego_poses[i - 1]["rotation"])) % (2 * math.pi)))
        can[17] = can[17] - 360.0 if can[17] > 180.0 else can[17]
    can[3:7] = pose["rotation"]
    can[7:10] = message["accel"]
    can[10:13] = message["rotation_rate"]
    can[13:16] = message["vel"]
    can[16] = yaw % (2 * math.pi)
    vel, accel = np.asarray(message["vel"], dtype=np.float64), np.asarray(message["accel"], dtype=np.float64)
    # nuScenes ego (x forward, y left) -> ours (x right, y forward)
    status = np.array([-vel[1], vel[0], -accel[1], accel[0], float(message["rotation_rate"][2])])
    return can, status


def _objects(nusc, sample, samples, sample_index, i, g2l, cfg: ConvertConfig):
    from nuscenes.eval.detection.utils import (
        category_to_detection_name,
    )  # optional: nuscenes-devkit, the [nuscenes] extra  # optional: nuscenes-devkit, the [nuscenes] extra

    rot = g2l[:3, :3]
    rows = []
    for ann_token in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_token)
        name = category_to_detection_name(ann["category_name"])
        if name is None:
            continue
        if cfg.filter_empty_boxes and ann["num_lidar_pts"] + ann["num_radar_pts"] <= 0:
            continue
        centre = (g2l @ np.append(np.asarray(ann["translation"], dtype=np.float64), 1.0))[:3]
        if not (X_MIN < centre[0] < X_MAX and Y_MIN < centre[1] < Y_MAX):
            continue
        yaw = _yaw_in(rot, ann["rotation"])
        w, l, h = ann["size"]
        velocity = nusc.box_velocity(ann_token)
        velocity = np.nan_to_num(rot @ np.nan_to_num(velocity, nan=0.0))[:2]
        fut = np.zeros((FUTURE_STEPS, 2))
        fut_yaw = np.zeros(FUTURE_STEPS)
        fut_mask = np.zeros(FUTURE_STEPS, dtype=bool)
        nxt = ann["next"]
        for k in range(FUTURE_STEPS):
            if not nxt:
                break
            later = nusc.get("sample_annotation", nxt)
            if sample_index.get(later["sample_token"]) != i + 1 + k:
                break
            fut[k] = (g2l @ np.append(np.asarray(later["translation"], dtype=np.float64), 1.0))[:2]
            fut_yaw[k] = _yaw_in(rot, later["rotation"])
            fut_mask[k] = True
            nxt = later["next"]
        rows.append((np.array([*centre, w, l, h, yaw]), velocity, DETECTION_CLASSES.index(name), fut, fut_yaw, fut_mask))
    n = len(rows)
    if n == 0:
        return (np.zeros((0, 7)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, FUTURE_STEPS, 2)),
                np.zeros((0, FUTURE_STEPS)), np.zeros((0, FUTURE_STEPS), bool))
    return (np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]), np.array([r[2] for r in rows], np.int64),
            np.stack([r[3] for r in rows]), np.stack([r[4] for r in rows]), np.stack([r[5] for r in rows]))


def _yaw_in(g2l_rotation: np.ndarray, quaternion) -> float:
    """Yaw (rad, from +x counter-clockwise) in the lidar frame of a global (w,x,y,z) rotation."""
    r = g2l_rotation @ rotation_matrix(quaternion)
    return math.atan2(r[1, 0], r[0, 0])


# ----------------------------------------------------------------------------------------------
# Cameras


def _cameras(nusc, sample, ego2lidar: np.ndarray, cfg: ConvertConfig):
    """images (6,3,H,W) uint8 (or a (6,3,0,0) placeholder when lazy), intrinsics (6,3,3),
    cam2ego (6,4,4) camera-to-lidar, and the 6 JPEG paths."""
    intrinsics, cam2ego, paths, images = [], [], [], []
    for channel in CAMERAS:
        if channel not in sample["data"]:
            raise NuScenesDataError(f"sample {sample['token']} has no {channel} key frame; the converter needs all 6 cameras")
        sd = nusc.get("sample_data", sample["data"][channel])
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        k = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
        path = _image_path(nusc, sd["token"])
        scale = (1.0, 1.0)
        if cfg.image_size:
            scale = (cfg.image_size[1] / sd["width"], cfg.image_size[0] / sd["height"])
            k = np.diag([scale[0], scale[1], 1.0]) @ k
        intrinsics.append(k)
        cam2ego.append(ego2lidar @ transform(cs["rotation"], cs["translation"]))
        paths.append(path)
        if cfg.images == "copy":
            images.append(load_image(path, tuple(cfg.image_size)))
    if cfg.images == "copy":
        stacked = np.stack(images)
    else:
        stacked = np.zeros((len(CAMERAS), 3, 0, 0), dtype=np.uint8)
    return stacked, np.stack(intrinsics), np.stack(cam2ego), paths


def _image_path(nusc, sample_data_token: str) -> str:
    """Absolute path of a sample_data file (the index must not depend on the working folder)."""
    return str((Path(nusc.dataroot) / nusc.get("sample_data", sample_data_token)["filename"]).resolve())


def open_lazy_store(out_dir, split: str, verify: bool = True) -> LazyImageStore:
    """A split converted with images='lazy', its images read on access."""
    return LazyImageStore(Store(out_dir, split, verify=verify), Path(out_dir) / split / IMAGE_INDEX)
