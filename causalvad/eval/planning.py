"""Open-loop planning metrics: L2 and collision rate at 1/2/3 s, as VAD (ST-P3) and UniAD report them.

Facts followed (hustvl/VAD ``planner/metric_stp3.py`` and ``VAD.compute_planner_metric_stp3``):

* Positions are in the ego frame at t=0 (x right, y forward, metres), one per 0.5 s step,
  six steps (3 s). Only frames whose GT ego future is complete (all six steps valid: VAD's
  ``fut_valid_flag``) count; the others are left out of every mean.
* L2 at step k: Euclidean distance between predicted and GT ego positions (m).
* Collision at step k (``collision="grid"``, VAD's way): the GT boxes of vehicles and humans
  (``geometry.COLLISION_CLASSES``) at future step k (centre ``agent_future[:, k]``, heading
  ``agent_future_yaw[:, k]``, size from ``boxes[:, 3:5]``, only where ``agent_future_mask``) are
  rasterised on a 0.5 m grid over +-50 m; the ego box (4.084 m long, 1.85 m wide, centre 0.5 m
  ahead of the trajectory point, axis-aligned: never rotated) placed at the predicted position
  of step k is rasterised on the same grid; the step collides when the two share a cell.
  Steps where the *GT* ego trajectory collides under the same test are set to "no collision"
  (they still count in the denominator).
* ``collision="polygon"`` (SparseDrive's way): the ego box is rotated along the path heading
  (SparseDrive's ``get_yaw``: central differences over [origin, p1..p6], the last step a
  backward difference; if the path moves less than 0.5 m from its first to its last point,
  heading = straight ahead), its centre 0.5 m ahead along that heading, and the step collides
  when the ego polygon intersects (touching counts) any rotated GT agent polygon of that step;
  the GT-collision rule is the same.
* Protocol ``"stp3"`` (VAD's, the default): the value at N s is the mean over steps k = 1..2N,
  then the mean over frames. Protocol ``"uniad"``: the value at step 2N, then the mean over
  frames. ``avg`` is the mean of the 1, 2 and 3 s values. Collision is reported in percent.

Our choices (where VAD's code is an implementation detail, not a definition):

* Rasterisation rule: a cell belongs to a box when the cell's centre lies inside the box
  (boundary included). VAD rounds agent corners to pixel indices and fills with OpenCV, and
  truncates the shifted ego footprint to pixel indices, which can move either box by up to
  half a cell (0.25 m); we use one rule for both so that a hand-computed case is exact. Cells
  outside the +-50 m grid are dropped (VAD clips them to the border cells).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from causalvad.data.sample import DrivingSample
from causalvad.geometry import COLLISION_CLASSES, FUTURE_STEPS, STEP_S, box_corners

PROTOCOLS = ("stp3", "uniad")
COLLISION_METHODS = ("grid", "polygon")
HORIZONS = ("1s", "2s", "3s")


@dataclass
class PlanningMetricConfig:
    """Every number of the planning metric; the defaults are VAD's."""

    protocol: str = "stp3"             # "stp3" (mean over steps up to the horizon) or "uniad" (value at the horizon)
    collision: str = "grid"            # "grid" (VAD, axis-aligned ego box on a 0.5 m grid) or "polygon" (SparseDrive)
    ego_length: float = 4.084          # m, along the heading
    ego_width: float = 1.85            # m, across it
    ego_center_offset: float = 0.5     # m, box centre ahead of the trajectory point
    grid_resolution: float = 0.5       # m per cell
    grid_half_extent: float = 50.0     # m, the grid covers [-50, 50] in x and y
    polygon_still_threshold: float = 0.5  # m: SparseDrive's "path too short for a heading" rule
    collision_classes: tuple = COLLISION_CLASSES

    def check(self) -> "PlanningMetricConfig":
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"planning metric: protocol {self.protocol!r} is unknown; expected one of {PROTOCOLS}")
        if self.collision not in COLLISION_METHODS:
            raise ValueError(f"planning metric: collision {self.collision!r} is unknown; expected one of {COLLISION_METHODS}")
        return self


@dataclass
class PlanningPerFrame:
    """Per-frame, per-step raw values, F frames, T = 6 steps.

    token (F,) str; valid (F,) bool: the GT future is complete (only these frames are scored);
    l2 (F,T) m; collision (F,T) bool: the plan collides at that step and the GT does not;
    gt_collision (F,T) bool: the GT trajectory itself collides (those steps are set to 0).
    """

    token: np.ndarray
    valid: np.ndarray
    l2: np.ndarray
    collision: np.ndarray
    gt_collision: np.ndarray
    collision_method: str

    def select(self, index) -> "PlanningPerFrame":
        index = np.asarray(index)
        return PlanningPerFrame(self.token[index], self.valid[index], self.l2[index], self.collision[index],
                                self.gt_collision[index], self.collision_method)

    def __len__(self) -> int:
        return len(self.token)


# ----------------------------------------------------------------------------------------------
# Geometry helpers
# ----------------------------------------------------------------------------------------------

def _agents_at_steps(sample: DrivingSample, classes: tuple) -> tuple[np.ndarray, np.ndarray]:
    """GT obstacle boxes per future step: params (N,T,5) = x, y, yaw, length, width; valid (N,T)."""
    keep = np.isin(sample.labels, np.asarray(classes, dtype=np.int64))
    n = int(keep.sum())
    params = np.zeros((n, FUTURE_STEPS, 5))
    if n:
        params[:, :, 0:2] = sample.agent_future[keep]
        params[:, :, 2] = sample.agent_future_yaw[keep]
        params[:, :, 3] = sample.boxes[keep, 4][:, None]  # length (along the heading)
        params[:, :, 4] = sample.boxes[keep, 3][:, None]  # width
    valid = sample.agent_future_mask[keep].astype(bool) if n else np.zeros((0, FUTURE_STEPS), bool)
    return params, valid


def _ego_cell_centres(positions: np.ndarray, cfg: PlanningMetricConfig) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the grid cells covered by the axis-aligned ego box at each position.

    positions (T,2) m -> centres (T,K,2) m, mask (T,K) bool (K = the largest footprint window)."""
    res, half = cfg.grid_resolution, cfg.grid_half_extent
    n_cells = int(round(2 * half / res))
    cx = positions[:, 0]
    cy = positions[:, 1] + cfg.ego_center_offset
    hx, hy = cfg.ego_width / 2, cfg.ego_length / 2
    eps = 1e-9
    # cell j has centre -half + (j + 0.5) * res; keep centres within [c - h, c + h]
    j0 = np.ceil((cx - hx + half) / res - 0.5 - eps).astype(int)
    j1 = np.floor((cx + hx + half) / res - 0.5 + eps).astype(int)
    i0 = np.ceil((cy - hy + half) / res - 0.5 - eps).astype(int)
    i1 = np.floor((cy + hy + half) / res - 0.5 + eps).astype(int)
    wx = int(np.ceil(cfg.ego_width / res)) + 1
    wy = int(np.ceil(cfg.ego_length / res)) + 1
    dj, di = np.meshgrid(np.arange(wx), np.arange(wy), indexing="xy")
    jj = j0[:, None] + dj.reshape(1, -1)
    ii = i0[:, None] + di.reshape(1, -1)
    mask = (jj <= j1[:, None]) & (ii <= i1[:, None]) & (jj >= 0) & (jj < n_cells) & (ii >= 0) & (ii < n_cells)
    centres = np.stack([-half + (jj + 0.5) * res, -half + (ii + 0.5) * res], axis=-1)
    return centres, mask


def _points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """points (T,K,2), boxes (N,T,5) x,y,yaw,length,width -> inside (N,T,K) bool, boundary included."""
    d = points[None, :, :, :] - boxes[:, :, None, 0:2]
    cos, sin = np.cos(boxes[:, :, 2])[..., None], np.sin(boxes[:, :, 2])[..., None]
    along = d[..., 0] * cos + d[..., 1] * sin
    across = -d[..., 0] * sin + d[..., 1] * cos
    eps = 1e-9
    return (np.abs(along) <= boxes[:, :, 3, None] / 2 + eps) & (np.abs(across) <= boxes[:, :, 4, None] / 2 + eps)


def grid_collisions(traj: np.ndarray, agents: np.ndarray, agents_valid: np.ndarray, cfg: PlanningMetricConfig) -> np.ndarray:
    """VAD's box collision per step: traj (T,2) m, agents (N,T,5), agents_valid (N,T) -> (T,) bool.

    Two rasterised boxes share a cell exactly when some ego-footprint cell centre lies inside an
    agent box, so the full 200x200 occupancy grid never has to be built."""
    if len(agents) == 0:
        return np.zeros(len(traj), bool)
    centres, mask = _ego_cell_centres(traj, cfg)
    inside = _points_in_boxes(centres, agents) & mask[None] & agents_valid[:, :, None]
    return inside.any(axis=(0, 2))


def sparsedrive_heading(traj: np.ndarray, still_threshold: float = 0.5) -> np.ndarray:
    """SparseDrive's path heading: traj (T,2) -> yaw (T,) rad (our frame: straight ahead = pi/2)."""
    if np.linalg.norm(traj[-1] - traj[0]) < still_threshold:
        return np.full(len(traj), np.pi / 2)
    padded = np.concatenate([np.zeros((1, 2)), traj], axis=0)  # the origin before step 1
    yaw = np.empty(len(traj))
    yaw[:-1] = np.arctan2(padded[2:, 1] - padded[:-2, 1], padded[2:, 0] - padded[:-2, 0])
    yaw[-1] = np.arctan2(padded[-1, 1] - padded[-2, 1], padded[-1, 0] - padded[-2, 0])
    return yaw


def _box_corners(params: np.ndarray) -> np.ndarray:
    """params (...,5) x, y, yaw, length, width -> corners (...,4,2)."""
    return box_corners(params[..., :2], params[..., 2], params[..., 4], params[..., 3])


def polygon_collisions(traj: np.ndarray, agents: np.ndarray, agents_valid: np.ndarray, cfg: PlanningMetricConfig) -> np.ndarray:
    """SparseDrive's collision per step: rotated ego polygon against rotated agent polygons -> (T,) bool."""
    import shapely  # heavy: shapely

    if len(agents) == 0:
        return np.zeros(len(traj), bool)
    yaw = sparsedrive_heading(traj, cfg.polygon_still_threshold)
    centre = traj + cfg.ego_center_offset * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    ego = np.concatenate([centre, yaw[:, None], np.full((len(traj), 1), cfg.ego_length),
                          np.full((len(traj), 1), cfg.ego_width)], axis=-1)
    ego_polys = shapely.polygons(_box_corners(ego))            # (T,)
    agent_polys = shapely.polygons(_box_corners(agents))       # (N,T)
    hits = shapely.intersects(agent_polys, ego_polys[None, :]) & agents_valid
    return hits.any(axis=0)


# ----------------------------------------------------------------------------------------------
# Per frame, then aggregated
# ----------------------------------------------------------------------------------------------

def planning_per_frame(plans, samples: Sequence[DrivingSample], collision: str = "grid",
                       config: PlanningMetricConfig | None = None) -> PlanningPerFrame:
    """Raw per-step L2 and collision for every frame.

    plans (F,6,2) predicted ego positions (ego frame, m), in the order of ``samples``."""
    cfg = PlanningMetricConfig(collision=collision) if config is None else config
    cfg.check()
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (FUTURE_STEPS, 2):
        raise ValueError(f"planning metric: plans must have shape (F, {FUTURE_STEPS}, 2) positions, got {plans.shape}")
    if len(plans) != len(samples):
        raise ValueError(f"planning metric: {len(plans)} plans for {len(samples)} samples; give one plan per sample, in order")
    if not np.all(np.isfinite(plans)):
        raise ValueError("planning metric: plans hold NaN or inf")
    test = grid_collisions if cfg.collision == "grid" else polygon_collisions
    f = len(samples)
    valid = np.zeros(f, bool)
    l2 = np.zeros((f, FUTURE_STEPS))
    coll = np.zeros((f, FUTURE_STEPS), bool)
    gt_coll = np.zeros((f, FUTURE_STEPS), bool)
    for i, sample in enumerate(samples):
        valid[i] = bool(np.all(sample.ego_future_mask))
        gt = np.asarray(sample.ego_future, dtype=np.float64)
        l2[i] = np.linalg.norm(plans[i] - gt, axis=-1)
        if not valid[i]:
            continue
        agents, agents_valid = _agents_at_steps(sample, cfg.collision_classes)
        gt_coll[i] = test(gt, agents, agents_valid, cfg)
        coll[i] = test(plans[i], agents, agents_valid, cfg) & ~gt_coll[i]
    tokens = np.array([s.token for s in samples], dtype=np.str_)
    return PlanningPerFrame(tokens, valid, l2, coll, gt_coll, cfg.collision)


def _horizon_values(values: np.ndarray, protocol: str) -> dict[str, np.ndarray]:
    """values (F,T) per step -> {"1s","2s","3s"}: (F,) per the protocol."""
    out = {}
    for n, name in enumerate(HORIZONS, start=1):
        steps = int(round(n / STEP_S))  # 2N steps of 0.5 s
        out[name] = values[:, :steps].mean(axis=1) if protocol == "stp3" else values[:, steps - 1]
    return out


def planning_scores_per_frame(per_frame: PlanningPerFrame, protocol: str = "stp3") -> dict[str, np.ndarray]:
    """Per-frame scores whose mean over valid frames is ``summarize_planning``'s value.

    Keys "L2.1s", "L2.2s", "L2.3s", "L2.avg" (m) and "collision.1s" ... "collision.avg" (%)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"planning metric: protocol {protocol!r} is unknown; expected one of {PROTOCOLS}")
    out = {}
    for metric, values, scale in (("L2", per_frame.l2, 1.0), ("collision", per_frame.collision.astype(float), 100.0)):
        per_h = _horizon_values(values, protocol)
        for name, v in per_h.items():
            out[f"{metric}.{name}"] = v * scale
        out[f"{metric}.avg"] = np.mean([per_h[h] for h in HORIZONS], axis=0) * scale
    return out


def summarize_planning(per_frame: PlanningPerFrame, protocol: str = "stp3") -> dict:
    """Mean over the valid frames of ``planning_scores_per_frame``, in the METRICS.json layout."""
    scores = planning_scores_per_frame(per_frame, protocol)
    valid = per_frame.valid
    n = int(valid.sum())
    result: dict = {"L2": {}, "collision": {}}
    for key, values in scores.items():
        metric, horizon = key.split(".")
        result[metric][horizon] = float(values[valid].mean()) if n else float("nan")
    result["protocol"] = protocol
    result["collision_method"] = per_frame.collision_method
    result["num_frames"] = n
    result["num_frames_skipped"] = int(len(valid) - n)
    result["gt_collision_steps"] = int(per_frame.gt_collision[valid].sum())
    return result


def planning_metrics(plans, samples: Sequence[DrivingSample], protocol: str = "stp3", collision: str = "grid",
                     config: PlanningMetricConfig | None = None) -> dict:
    """L2 (m) and collision (%) at 1/2/3 s and their "avg", for plans (F,6,2) against ``samples``.

    Returns {"L2": {"1s","2s","3s","avg"}, "collision": {...}, "protocol", "collision_method",
    "num_frames" (frames scored: full GT future), "num_frames_skipped", "gt_collision_steps"}.
    A ``config`` given overrides ``protocol`` and ``collision``."""
    cfg = config if config is not None else PlanningMetricConfig(protocol=protocol, collision=collision)
    cfg.check()
    return summarize_planning(planning_per_frame(plans, samples, config=cfg), cfg.protocol)
