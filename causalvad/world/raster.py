"""The LiDAR-like BEV raster (C=3, H, W) float32 on the grid of ``causalvad.geometry``.

Channels:
  0 occupancy: 1 in the footprint of an object at t=0; 0.5 where an object was 0.5 s ago and
    is not any more (the motion cue); rain clutter adds spurious returns.
  1 height (m): the top of the object in the cell (max), curbs 0.15 m; noisy.
  2 intensity (0..1): the object's reflectivity (drawn per object, independent of its class),
    lane paint 0.8 (dividers), crossing stripes 0.9, curbs 0.4; noisy.
An object's class is never written: a model must infer it from footprint, height and motion.
Weather w in [0,1] raises dropout (lost returns: raster_dropout + 0.25 w), noise
(raster_noise * (1 + 2 w)) and clutter (0.01 w of the cells). Values are quantised to 1/64 so
that shards compress.
"""

from __future__ import annotations

import numpy as np

from causalvad.geometry import X_MAX, X_MIN, Y_MAX, Y_MIN
from causalvad.world.config import WorldConfig

PAINT_INTENSITY = {"yellow": 0.8, "white": 0.8, "crossing": 0.9, "curb": 0.4}
CURB_HEIGHT = 0.15


def _cells(xy: np.ndarray, height: int, width: int):
    """Metres (N,2) -> (rows, cols) int arrays and a validity mask."""
    col = np.floor((xy[:, 0] - X_MIN) / (X_MAX - X_MIN) * width).astype(np.int64)
    row = np.floor((xy[:, 1] - Y_MIN) / (Y_MAX - Y_MIN) * height).astype(np.int64)
    ok = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return row[ok], col[ok]


def _densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """(P,2) polyline -> its first point, then every segment cut into ceil(length / spacing) equal
    steps (at least one), each step's end point: (1 + sum of steps, 2).

    One vectorised pass instead of a Python loop per segment (it runs for every map piece of
    every rendered frame); the arithmetic is the loop's, so the bytes are too."""
    if len(points) < 2:
        return points[:1].copy()
    seg = np.diff(points, axis=0)
    steps = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / spacing).astype(int))
    owner = np.repeat(np.arange(len(seg)), steps)  # the segment of each new point
    k = np.arange(len(owner)) - np.repeat(np.cumsum(steps) - steps, steps) + 1  # 1..steps within its segment
    return np.concatenate([points[:1], points[:-1][owner] + seg[owner] * (k / steps[owner])[:, None]])


def footprint_mask(box: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells (rows, cols) whose centres lie in a box (x, y, w, l, yaw); always the centre cell."""
    x, y, w, l, yaw = box
    reach = np.hypot(w, l) / 2
    r0, r1 = np.searchsorted(ys, y - reach), np.searchsorted(ys, y + reach)
    c0, c1 = np.searchsorted(xs, x - reach), np.searchsorted(xs, x + reach)
    gy, gx = np.meshgrid(ys[r0:r1], xs[c0:c1], indexing="ij")
    dx, dy = gx - x, gy - y
    c, s = np.cos(yaw), np.sin(yaw)
    along = dx * c + dy * s
    across = -dx * s + dy * c
    inside = (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2)
    rows, cols = np.nonzero(inside)
    rows, cols = rows + r0, cols + c0
    H, W = len(ys), len(xs)
    cr = int(np.floor((y - Y_MIN) / (Y_MAX - Y_MIN) * H))
    cc = int(np.floor((x - X_MIN) / (X_MAX - X_MIN) * W))
    if 0 <= cr < H and 0 <= cc < W:
        rows, cols = np.append(rows, cr), np.append(cols, cc)
    return rows, cols


def render_raster(boxes: np.ndarray, prev_xy: np.ndarray, prev_yaw: np.ndarray, reflectivity: np.ndarray,
                  map_pieces: list, weather: float, cfg: WorldConfig, rng: np.random.Generator,
                  common_noise: bool = False) -> np.ndarray:
    """boxes (N,7) ego frame at t; prev_xy (N,2) / prev_yaw (N,) the same objects 0.5 s earlier;
    map_pieces [(label, paint, (P,2) ego-frame points)] -> raster (3,H,W) float32.

    ``common_noise``: draw every noise field over the whole grid, so that ``rng`` is consumed the
    same way whatever the content; two scenes that differ in one object (or in the weather
    level) then get the same noise everywhere else. Off by default (the world's own draws).
    """
    H, W = cfg.raster_height, cfg.raster_width
    ys = Y_MIN + (np.arange(H) + 0.5) * (Y_MAX - Y_MIN) / H
    xs = X_MIN + (np.arange(W) + 0.5) * (X_MAX - X_MIN) / W
    occ = np.zeros((H, W), np.float32)
    height = np.zeros((H, W), np.float32)
    inten = np.zeros((H, W), np.float32)
    cell = min((X_MAX - X_MIN) / W, (Y_MAX - Y_MIN) / H)
    for label, paint, pts in map_pieces:
        if paint == "crossing":
            from matplotlib.path import Path as MplPath  # heavy: matplotlib

            lo, hi = pts.min(axis=0), pts.max(axis=0)
            r0, r1 = np.searchsorted(ys, lo[1]), np.searchsorted(ys, hi[1])
            c0, c1 = np.searchsorted(xs, lo[0]), np.searchsorted(xs, hi[0])
            if r1 <= r0 or c1 <= c0:
                continue
            gy, gx = np.meshgrid(ys[r0:r1], xs[c0:c1], indexing="ij")
            inside = MplPath(pts).contains_points(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
            sub = inten[r0:r1, c0:c1]
            sub[inside] = np.maximum(sub[inside], PAINT_INTENSITY[paint])
            continue
        dense = _densify(pts, cell * 0.5)
        rows, cols = _cells(dense, H, W)
        inten[rows, cols] = np.maximum(inten[rows, cols], PAINT_INTENSITY[paint])
        if paint == "curb":
            height[rows, cols] = np.maximum(height[rows, cols], CURB_HEIGHT)
    # Motion cue first (0.5), then the present footprints (1) on top.
    for j in range(len(boxes)):
        w, l = boxes[j, 3], boxes[j, 4]
        rows, cols = footprint_mask(np.array([prev_xy[j, 0], prev_xy[j, 1], w, l, prev_yaw[j]]), ys, xs)
        occ[rows, cols] = np.maximum(occ[rows, cols], 0.5)
    for j in range(len(boxes)):
        x, y, _, w, l, h, yaw = boxes[j]
        rows, cols = footprint_mask(np.array([x, y, w, l, yaw]), ys, xs)
        occ[rows, cols] = 1.0
        height[rows, cols] = np.maximum(height[rows, cols], h)
        inten[rows, cols] = reflectivity[j]
    # Sensor effects.
    sigma = cfg.raster_noise * (1 + 2 * weather)
    returns = (occ > 0) | (height > 0) | (inten > 0)
    n_ret = int(returns.sum())
    if common_noise:
        return _common_noise(occ, height, inten, returns, sigma, weather, cfg, rng)
    if sigma > 0 and n_ret:
        height[returns] = np.maximum(0.0, height[returns] + rng.normal(0, sigma, n_ret).astype(np.float32))
        inten[returns] = np.clip(inten[returns] + rng.normal(0, sigma, n_ret).astype(np.float32), 0, 1)
    clutter = rng.random((H, W)) < 0.01 * weather
    occ[clutter] = np.maximum(occ[clutter], 1.0)
    height[clutter] = np.maximum(height[clutter], rng.uniform(0.05, 0.4, int(clutter.sum())).astype(np.float32))
    dropout = rng.random((H, W)) < cfg.raster_dropout + 0.25 * weather
    raster = np.stack([occ, height, inten])
    raster[:, dropout] = 0.0
    return (np.round(raster * 64) / 64).astype(np.float32)


def _common_noise(occ, height, inten, returns, sigma, weather, cfg: WorldConfig, rng: np.random.Generator) -> np.ndarray:
    """The sensor effects of ``render_raster`` with content-independent draws (same per-cell
    statistics: noise on returns, clutter, dropout)."""
    shape = occ.shape
    z_height = rng.standard_normal(shape).astype(np.float32)
    z_inten = rng.standard_normal(shape).astype(np.float32)
    u_clutter, clutter_height, u_dropout = rng.random(shape), rng.uniform(0.05, 0.4, shape).astype(np.float32), rng.random(shape)
    height[returns] = np.maximum(0.0, height[returns] + np.float32(sigma) * z_height[returns])
    inten[returns] = np.clip(inten[returns] + np.float32(sigma) * z_inten[returns], 0, 1)
    clutter = u_clutter < 0.01 * weather
    occ[clutter] = np.maximum(occ[clutter], 1.0)
    height[clutter] = np.maximum(height[clutter], clutter_height[clutter])
    raster = np.stack([occ, height, inten])
    raster[:, u_dropout < cfg.raster_dropout + 0.25 * weather] = 0.0
    return (np.round(raster * 64) / 64).astype(np.float32)
