"""Frame, grid and class conventions shared by the world, the model and the metrics.

Ego frame at t=0: x to the right, y forward, metres; yaw in radians from +x, counter-clockwise
(a car driving along +y has yaw pi/2). Key frames are 0.5 s apart.

Grids (the world's BEV raster and the model's BEV queries) cover the perception range with
row i at y = Y_MIN + (i + 0.5) * (Y_MAX - Y_MIN) / H (row 0 is the rearmost) and column j at
x = X_MIN + (j + 0.5) * (X_MAX - X_MIN) / W (column 0 is the leftmost).
"""

from __future__ import annotations

import numpy as np

X_MIN, X_MAX = -15.0, 15.0  # lateral, metres
Y_MIN, Y_MAX = -30.0, 30.0  # longitudinal, metres
Z_MIN, Z_MAX = -2.0, 2.0
PERCEPTION_RANGE = (X_MIN, X_MAX, Y_MIN, Y_MAX)

STEP_S = 0.5  # seconds between key frames
HISTORY_STEPS = 4  # t = -2.0 ... -0.5 s
FUTURE_STEPS = 6  # t = 0.5 ... 3.0 s
MAP_POINTS = 20  # points per map polyline

DETECTION_CLASSES = (
    "car", "truck", "construction_vehicle", "bus", "trailer",
    "barrier", "motorcycle", "bicycle", "pedestrian", "traffic_cone",
)
MAP_CLASSES = ("divider", "ped_crossing", "boundary")
COMMANDS = ("right", "left", "straight")
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")

# Classes that count as obstacles for the planning collision metric: nuScenes vehicle.* and
# human.* (barriers and traffic cones never count).
COLLISION_CLASSES = tuple(
    i for i, name in enumerate(DETECTION_CLASSES) if name not in ("barrier", "traffic_cone")
)

COMMAND_THRESHOLD_M = 2.0


def command_from_future(ego_future: np.ndarray, ego_future_mask: np.ndarray | None = None) -> int:
    """VAD's rule on the last valid future position (ego frame, metres):
    x >= 2 m -> 0 (right), x <= -2 m -> 1 (left), else 2 (straight)."""
    future = np.asarray(ego_future, dtype=np.float64)
    if ego_future_mask is not None:
        valid = np.flatnonzero(np.asarray(ego_future_mask, dtype=bool))
        if valid.size == 0:
            return 2
        future = future[: valid[-1] + 1]
    final_x = float(future[-1, 0])
    if final_x >= COMMAND_THRESHOLD_M:
        return 0
    if final_x <= -COMMAND_THRESHOLD_M:
        return 1
    return 2


def box_corners(xy: np.ndarray, yaw: np.ndarray, width, length) -> np.ndarray:
    """Corners (...,4,2) of boxes centred at ``xy`` (...,2) m with heading ``yaw`` (...) rad, length
    along the heading and width across it: front-left, rear-left, rear-right, front-right
    (counter-clockwise)."""
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    half_length = np.asarray(length)[..., None] / 2
    half_width = np.asarray(width)[..., None] / 2
    along = np.array([1.0, -1.0, -1.0, 1.0]) * half_length
    across = np.array([1.0, 1.0, -1.0, -1.0]) * half_width
    x = np.asarray(xy)[..., 0:1] + along * c - across * s
    y = np.asarray(xy)[..., 1:2] + along * s + across * c
    return np.stack([x, y], axis=-1)


def resample_polyline(points: np.ndarray, num: int | None = None, spacing: float | None = None) -> np.ndarray:
    """(P,2) m -> points evenly spaced along the polyline's length: ``num`` of them, or one every
    ``spacing`` metres (repeated points are dropped first; a degenerate line repeats its point)."""
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    if len(points) < 2:
        n = num or 2
        return np.repeat(points[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if num is None:
        num = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    targets = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(targets, s, points[:, 0]), np.interp(targets, s, points[:, 1])], axis=1)


def resample_polylines(points: np.ndarray, num: int) -> np.ndarray:
    """Batched ``resample_polyline(p, num)``: (N,P,2) m -> (N,num,2) m, every line resampled to
    ``num`` points evenly spaced along its length, with the same numbers as the one-line version
    (repeated points, closer than 1e-9 m to the previous point, are dropped first; a line with
    fewer than two points left repeats its first point). P >= 1; float64 throughout; memory
    about 40 * N * (num + P) bytes, so pass a few thousand lines at a time."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 2 or points.shape[1] < 1:
        raise ValueError(f"resample_polylines: points must be (N,P,2) with P >= 1, got {points.shape}")
    n_lines, n_pts = points.shape[:2]
    if n_lines == 0 or n_pts == 1:
        return np.repeat(points[:, :1], num, axis=1)
    diff = np.diff(points, axis=1)
    seg = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])     # (N,P-1), as np.linalg.norm
    keep = np.concatenate([np.ones((n_lines, 1), bool), seg > 1e-9], axis=1)    # (N,P)
    count = keep.sum(axis=1)                                                    # (N,) points kept
    # kept points first, in order; the tail repeats the last kept point (zero-length segments)
    order = np.argsort(~keep, axis=1, kind="stable")
    slot = np.minimum(np.arange(n_pts)[None], (count - 1)[:, None])
    rows = np.arange(n_lines)[:, None]
    kept = points[rows, order[rows, slot]]                                      # (N,P,2)
    diff = np.diff(kept, axis=1)
    step = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])    # (N,P-1), 0 in the tail
    s = np.concatenate([np.zeros((n_lines, 1)), np.cumsum(step, axis=1)], axis=1)   # (N,P) arc length
    total = s[:, -1]
    # np.linspace(0, total, num) line by line (the batched linspace changes formula as soon as one
    # line has zero length)
    if num > 1:
        targets = np.arange(num)[None] * (total / (num - 1))[:, None] + 0.0     # (N,num)
        targets[:, -1] = total
    else:
        targets = np.zeros((n_lines, num))
    # np.interp line by line: segment j with s[j] <= t < s[j+1]; t at or past the end -> last point
    j = np.zeros(targets.shape, np.int64)
    for k in range(1, n_pts):
        j += s[:, k:k + 1] <= targets
    last = j >= (count - 1)[:, None]
    j = np.minimum(j, np.maximum(count - 2, 0)[:, None]) + rows * n_pts          # flat index of s[row, j]
    s_flat = s.reshape(-1)
    x0, x1 = s_flat[j], s_flat[j + 1]                                            # (N,num)
    at_knot = targets == x0
    end = rows[:, 0] * n_pts + count - 1                                         # flat index of the last kept point
    out = np.empty((n_lines, num, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        for d in range(2):  # one coordinate at a time: numpy is slow on a trailing axis of 2
            fp = np.ascontiguousarray(kept[:, :, d]).reshape(-1)
            y0, y1 = fp[j], fp[j + 1]
            slope = (y1 - y0) / (x1 - x0)
            val = slope * (targets - x0) + y0
            val[at_knot] = y0[at_knot]
            bad = np.isnan(val)
            if bad.any():  # np.interp's fallbacks: from the segment's other end, then its flat value
                val = np.where(bad, slope * (targets - x1) + y1, val)
                val = np.where(np.isnan(val) & (y0 == y1), y0, val)
            out[:, :, d] = np.where(last, fp[end][:, None], val)
    degenerate = count < 2
    if degenerate.any():
        out[degenerate] = points[degenerate, :1]
    return out


def grid_centres(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres of a (height, width) grid over the perception range: ys (height,), xs (width,), metres."""
    ys = Y_MIN + (np.arange(height) + 0.5) * (Y_MAX - Y_MIN) / height
    xs = X_MIN + (np.arange(width) + 0.5) * (X_MAX - X_MIN) / width
    return ys, xs


def normalize_xy(xy):
    """Metres in the perception range -> [0, 1] (works on numpy arrays and torch tensors)."""
    x = (xy[..., 0] - X_MIN) / (X_MAX - X_MIN)
    y = (xy[..., 1] - Y_MIN) / (Y_MAX - Y_MIN)
    if isinstance(xy, np.ndarray):
        return np.stack([x, y], axis=-1)
    import torch  # heavy: torch

    return torch.stack([x, y], dim=-1)


def denormalize_xy(uv):
    """[0, 1] -> metres in the perception range (numpy or torch)."""
    x = uv[..., 0] * (X_MAX - X_MIN) + X_MIN
    y = uv[..., 1] * (Y_MAX - Y_MIN) + Y_MIN
    if isinstance(uv, np.ndarray):
        return np.stack([x, y], axis=-1)
    import torch  # heavy: torch

    return torch.stack([x, y], dim=-1)
