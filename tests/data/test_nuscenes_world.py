"""The hand-made nuScenes-style world (tests/nuscenes_world.py) is consistent with itself."""

from __future__ import annotations

import math

import numpy as np
from nuscenes_world import _rot, make_scene

from causalvad.data.sample import DrivingSample


def test_hand_made_world_is_consistent():
    frames = make_scene("s", frames=6)
    # an agent's first future step is where the next frame sees it
    for a, b in zip(frames, frames[1:]):
        for k, fut in enumerate(a.agent_future[:, 0]):
            same = [j for j in range(len(b.boxes)) if b.labels[j] == a.labels[k]]
            if same:
                assert min(np.linalg.norm(b.boxes[j, :2] - _shift(a, b, fut)) for j in same) < 1e-6
    assert {int(label) for s in frames for label in s.labels} == set(range(10))
    assert all(set(s.map_labels.tolist()) >= {0, 2} for s in frames)


def _shift(a: DrivingSample, b: DrivingSample, p):
    """Point p of a's ego frame in b's ego frame."""
    def to_global(s, q):
        return _rot(s.ego_pose[2] - math.pi / 2) @ q + s.ego_pose[:2]

    g = to_global(a, p)
    return _rot(-(b.ego_pose[2] - math.pi / 2)) @ (g - b.ego_pose[:2])
