"""Hand-built DrivingSamples for the metric tests: every field set explicitly, nothing random."""

from __future__ import annotations

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import command_from_future


def eval_sample(token: str = "f0", ego_future=None, ego_future_mask=None, boxes=None, labels=None,
                velocities=None, agent_future=None, agent_future_yaw=None, agent_future_mask=None,
                map_polylines=None, map_labels=None, ego_status=None, ego_history=None,
                context=None) -> DrivingSample:
    """A sample with the given fields; the rest zeros. boxes (N,7) x, y, z, w, l, h, yaw.

    Unless given, agents stand still at their box centre with their box heading."""
    t = np.arange(1, 7) * 0.5
    ego_future = np.stack([np.zeros(6), 5.0 * t], axis=1) if ego_future is None else np.asarray(ego_future, float)
    boxes = np.zeros((0, 7)) if boxes is None else np.asarray(boxes, float).reshape(-1, 7)
    n = len(boxes)
    labels = np.zeros(n, np.int64) if labels is None else np.asarray(labels, np.int64)
    if agent_future is None:
        agent_future = np.repeat(boxes[:, None, :2], 6, axis=1)
    if agent_future_yaw is None:
        agent_future_yaw = np.repeat(boxes[:, None, 6], 6, axis=1)
    if agent_future_mask is None:
        agent_future_mask = np.ones((n, 6), bool)
    map_polylines = np.zeros((0, 20, 2)) if map_polylines is None else np.asarray(map_polylines, float)
    map_labels = np.zeros(len(map_polylines), np.int64) if map_labels is None else np.asarray(map_labels, np.int64)
    can_bus = np.zeros(18)
    can_bus[3] = 1.0
    status = np.array([0.0, 5.0, 0.0, 0.0, 0.0]) if ego_status is None else np.asarray(ego_status, float)
    can_bus[13] = status[1]
    mask = np.ones(6, bool) if ego_future_mask is None else np.asarray(ego_future_mask, bool)
    return DrivingSample(
        token=token, scene="scene-0", timestamp=0.0, ego_pose=np.zeros(3),
        ego_history=np.zeros((4, 2)) if ego_history is None else np.asarray(ego_history, float),
        ego_future=ego_future, ego_future_mask=mask,
        ego_status=status, can_bus=can_bus, command=command_from_future(ego_future, mask),
        boxes=boxes, velocities=np.zeros((n, 2)) if velocities is None else np.asarray(velocities, float),
        labels=labels, agent_future=np.asarray(agent_future, float), agent_future_yaw=np.asarray(agent_future_yaw, float),
        agent_future_mask=np.asarray(agent_future_mask, bool), map_polylines=map_polylines, map_labels=map_labels,
        raster=np.zeros((1, 4, 4), np.float32), context={} if context is None else context,
    )


def test_eval_sample_is_a_valid_sample():
    s = eval_sample(boxes=[[0, 10, 0, 2, 4, 1.5, np.pi / 2]], labels=[0])
    s.validate()
    assert s.command == 2
