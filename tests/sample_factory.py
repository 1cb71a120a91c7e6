"""Small hand-made DrivingSamples for tests that must not depend on the world generator."""

from __future__ import annotations

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import command_from_future


def make_sample(index: int = 0, n_boxes: int = 3, n_map: int = 2, speed: float = 5.0, raster: bool = True,
                images: bool = False, scene: str = "scene-0", seed: int = 0) -> DrivingSample:
    rng = np.random.default_rng(seed * 1000 + index)
    t = np.arange(1, 7) * 0.5
    ego_future = np.stack([np.zeros(6), speed * t], axis=1)
    ego_history = np.stack([np.zeros(4), -speed * np.arange(4, 0, -1) * 0.5], axis=1)
    boxes = np.zeros((n_boxes, 7))
    boxes[:, 0] = rng.uniform(-10, 10, n_boxes)
    boxes[:, 1] = rng.uniform(-20, 20, n_boxes)
    boxes[:, 3:6] = [1.9, 4.5, 1.6]
    boxes[:, 6] = np.pi / 2
    velocities = np.stack([np.zeros(n_boxes), np.full(n_boxes, 3.0)], axis=1)
    agent_future = boxes[:, None, :2] + velocities[:, None, :] * t[None, :, None]
    map_polylines = np.zeros((n_map, 20, 2))
    for m in range(n_map):
        map_polylines[m, :, 0] = -1.75 + 3.5 * m
        map_polylines[m, :, 1] = np.linspace(-30, 30, 20)
    can_bus = np.zeros(18)
    can_bus[3] = 1.0
    can_bus[13] = speed
    return DrivingSample(
        token=f"{scene}-{index:03d}", scene=scene, timestamp=0.5 * index,
        ego_pose=np.array([0.0, speed * 0.5 * index, np.pi / 2]),
        ego_history=ego_history, ego_future=ego_future, ego_future_mask=np.ones(6, bool),
        ego_status=np.array([0.0, speed, 0.0, 0.0, 0.0]), can_bus=can_bus,
        command=command_from_future(ego_future),
        boxes=boxes, velocities=velocities, labels=rng.integers(0, 10, n_boxes),
        agent_future=agent_future, agent_future_yaw=np.full((n_boxes, 6), np.pi / 2),
        agent_future_mask=np.ones((n_boxes, 6), bool),
        map_polylines=map_polylines, map_labels=np.array([m % 3 for m in range(n_map)], dtype=np.int64),
        raster=rng.random((3, 100, 100)).astype(np.float32) if raster else None,
        images=rng.integers(0, 255, (6, 3, 16, 44), dtype=np.uint8) if images else None,
        intrinsics=np.tile(np.eye(3), (6, 1, 1)) if images else None,
        cam2ego=np.tile(np.eye(4), (6, 1, 1)) if images else None,
        context={"split": "test", "intersection": bool(index % 2)},
    )


def write_store(root, counts: dict, frames_per_scene: int = 4, num_shards: int = 1, speed=lambda i: 2.0 + i):
    """A store at ``root`` with ``counts[split]`` samples per split, scenes of ``frames_per_scene``
    frames named ``{split}-{k}``, split evenly over ``num_shards`` shards; ``speed(i)`` m/s."""
    from causalvad.data.store import StoreWriter

    for split, n in counts.items():
        writer = StoreWriter(root, split, {"test": True}, num_shards=num_shards)
        samples = [make_sample(i, scene=f"{split}-{i // frames_per_scene}", speed=speed(i)) for i in range(n)]
        step = -(-n // num_shards)
        for shard in range(num_shards):
            writer.write_shard(shard, samples[shard * step:(shard + 1) * step])
        writer.finish()
    return root
