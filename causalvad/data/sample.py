"""The sample contract: one key frame, everything in the ego frame at t=0.

Ego frame: x right, y forward, metres; yaw radians from +x counter-clockwise; 0.5 s steps
(see ``causalvad.geometry``). Every producer (the Causal Driving World, the nuScenes converter)
emits ``DrivingSample`` and every consumer (store, dataset, metrics) reads only this.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from causalvad.geometry import FUTURE_STEPS, HISTORY_STEPS, MAP_POINTS


@dataclass
class DrivingSample:
    """One key frame.

    Identity
      token (str): unique id of the frame; scene (str): id of the drive it belongs to;
      timestamp (float, s): time within the scene; ego_pose (3,) float64: x, y (m), yaw (rad)
      of the ego in the scene's global frame.
    Ego
      ego_history (4,2): positions at t = -2.0, -1.5, -1.0, -0.5 s.
      ego_future (6,2): positions at t = 0.5 ... 3.0 s; ego_future_mask (6,) bool.
      ego_status (5,): vx, vy (m/s, ego frame), ax, ay (m/s^2), yaw rate (rad/s).
      can_bus (18,): the vector VAD's CAN-bus MLP reads, in BEVFormer's final form:
        [0:3] ego translation since the previous key frame (global frame, m; 0 at a scene
        start), [3:7] ego->global rotation quaternion (w, x, y, z), [7:10] acceleration
        (m/s^2), [10:13] rotation rate (rad/s), [13:16] velocity (m/s), [16] yaw (rad, in
        [0, 2pi)), [17] yaw change since the previous key frame (degrees; 0 at a scene start).
      command (int): 0 right, 1 left, 2 straight (VAD's +-2 m rule on ego_future by default; the world's
      command_source=route applies it to the route ahead instead, and a pair's arms share the factual one).
    Objects (N boxes)
      boxes (N,7): x, y, z, w, l, h, yaw; l along the heading, w across it; metres, radians.
      velocities (N,2): vx, vy (m/s, ego frame). labels (N,) int64, 10-class order.
      agent_future (N,6,2): positions (ego frame, m) at t = 0.5 ... 3.0 s;
      agent_future_yaw (N,6) headings (rad); agent_future_mask (N,6) bool.
      agent_history (N,4,2) or None: positions (ego frame at t=0, m) at t = -2.0 ... -0.5 s, where
      the producer knows them (a privileged planner reads it; VAD never does). Optional: older
      stores and producers without agent tracks leave it None.
    Map (M polylines)
      map_polylines (M,20,2): evenly resampled points (m), cut to the perception range;
      map_labels (M,) int64: 0 divider, 1 ped_crossing, 2 boundary.
    Sensors (either or both)
      raster (C,H,W) float32: BEV raster over the perception range (grid of causalvad.geometry).
      images (6,3,H,W) uint8, cameras in nuScenes order; intrinsics (6,3,3) pixels;
      cam2ego (6,4,4) camera-to-ego transforms (camera frame: x right, y down, z forward).
    Latent
      context (dict): what the world drew (road type, active confounders, split); {} for real data.
    """

    token: str
    scene: str
    timestamp: float
    ego_pose: np.ndarray
    ego_history: np.ndarray
    ego_future: np.ndarray
    ego_future_mask: np.ndarray
    ego_status: np.ndarray
    can_bus: np.ndarray
    command: int
    boxes: np.ndarray
    velocities: np.ndarray
    labels: np.ndarray
    agent_future: np.ndarray
    agent_future_yaw: np.ndarray
    agent_future_mask: np.ndarray
    map_polylines: np.ndarray
    map_labels: np.ndarray
    raster: np.ndarray | None = None
    images: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    cam2ego: np.ndarray | None = None
    agent_history: np.ndarray | None = None
    context: dict = field(default_factory=dict)

    def validate(self, where: str = "sample") -> "DrivingSample":
        """Check every shape, dtype and finiteness; raise ValueError naming the field."""
        n = len(self.boxes)
        m = len(self.map_polylines)
        expected = {
            "ego_pose": ((3,), np.floating),
            "ego_history": ((HISTORY_STEPS, 2), np.floating),
            "ego_future": ((FUTURE_STEPS, 2), np.floating),
            "ego_future_mask": ((FUTURE_STEPS,), np.bool_),
            "ego_status": ((5,), np.floating),
            "can_bus": ((18,), np.floating),
            "boxes": ((n, 7), np.floating),
            "velocities": ((n, 2), np.floating),
            "labels": ((n,), np.integer),
            "agent_future": ((n, FUTURE_STEPS, 2), np.floating),
            "agent_future_yaw": ((n, FUTURE_STEPS), np.floating),
            "agent_future_mask": ((n, FUTURE_STEPS), np.bool_),
            "map_polylines": ((m, MAP_POINTS, 2), np.floating),
            "map_labels": ((m,), np.integer),
        }
        for name, (shape, kind) in expected.items():
            value = getattr(self, name)
            if not isinstance(value, np.ndarray):
                raise ValueError(f"{where} {self.token!r}: field {name!r} must be a numpy array, got {type(value).__name__}")
            if value.shape != shape:
                raise ValueError(f"{where} {self.token!r}: field {name!r} has shape {value.shape}, expected {shape}")
            if not np.issubdtype(value.dtype, kind):
                raise ValueError(f"{where} {self.token!r}: field {name!r} has dtype {value.dtype}, expected {kind.__name__}")
            if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
                raise ValueError(f"{where} {self.token!r}: field {name!r} holds NaN or inf")
        if self.agent_history is not None:
            h = self.agent_history
            if not isinstance(h, np.ndarray) or h.shape != (n, HISTORY_STEPS, 2) or not np.issubdtype(h.dtype, np.floating) or not np.all(np.isfinite(h)):
                raise ValueError(f"{where} {self.token!r}: field 'agent_history' must be finite float ({n}, {HISTORY_STEPS}, 2), "
                                 f"got {getattr(h, 'dtype', type(h).__name__)} {getattr(h, 'shape', '')}")
        if self.command not in (0, 1, 2):
            raise ValueError(f"{where} {self.token!r}: field 'command' is {self.command!r}, expected 0, 1 or 2")
        if self.raster is None and self.images is None:
            raise ValueError(f"{where} {self.token!r}: neither 'raster' nor 'images' is set; a sample needs a sensor")
        if self.raster is not None:
            if self.raster.ndim != 3 or self.raster.dtype != np.float32 or not np.all(np.isfinite(self.raster)):
                raise ValueError(f"{where} {self.token!r}: field 'raster' must be finite float32 (C,H,W), got {self.raster.dtype} {self.raster.shape}")
        if self.images is not None:
            if self.images.ndim != 4 or self.images.shape[:2] != (6, 3) or self.images.dtype != np.uint8:
                raise ValueError(f"{where} {self.token!r}: field 'images' must be uint8 (6,3,H,W), got {self.images.dtype} {self.images.shape}")
            if self.intrinsics is None or self.intrinsics.shape != (6, 3, 3):
                raise ValueError(f"{where} {self.token!r}: field 'intrinsics' must be (6,3,3) when images are set")
            if self.cam2ego is None or self.cam2ego.shape != (6, 4, 4):
                raise ValueError(f"{where} {self.token!r}: field 'cam2ego' must be (6,4,4) when images are set")
        return self

    def replace(self, **changes) -> "DrivingSample":
        return dataclasses.replace(self, **changes)


ARRAY_FIELDS = tuple(
    f.name for f in dataclasses.fields(DrivingSample) if f.name not in ("token", "scene", "timestamp", "command", "context")
)
