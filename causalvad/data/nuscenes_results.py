"""The devkit's detection results JSON, so ``nuscenes.eval.detection`` scores predictions directly.

Format (nuScenes detection challenge): ``{"meta": {...use_camera...}, "results": {sample_token:
[box, ...]}}`` with, per box, ``translation`` (3, global m), ``size`` (w, l, h m), ``rotation``
(w, x, y, z quaternion, global), ``velocity`` (2, global m/s), ``detection_name`` (one of the 10
classes), ``detection_score`` and ``attribute_name`` (mmdetection3d's rule: the class's moving
attribute above 0.2 m/s, else its default; '' for barriers and cones).

Boxes come in our ego frame (x right, y forward) of each sample and go to the global frame with
the sample's ``ego_pose`` (x, y, heading yaw); only yaw is written (no pitch or roll), and the
global z is the box z plus ``ego_z`` (0 for an export, whose lidar frame sits on the ground;
the lidar height above the ground frame for real nuScenes, which does not change the devkit's
scores since its matching uses the ground-plane centre distance). Every sample passed gets an
entry, empty if it has no box, as the devkit requires for its split; at most 500 boxes per
sample (the devkit's limit), the highest scored.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from causalvad.data.nuscenes_layout import (
    apply_2d,
    attribute_for,
    class_name,
    ego_to_global_ours,
    yaw_quaternion,
)
from causalvad.jsonfile import write_json

MAX_BOXES_PER_SAMPLE = 500


def _array(value, name: str, where: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"{where}: prediction field {name!r} is missing")
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=np.float64)


def per_sample_detections(predictions_file: Mapping, samples: Sequence) -> list[dict]:
    """A ``causalvad predict`` predictions dict (``token`` (N,), ``det_boxes`` (N,Q,7),
    ``det_velocities`` (N,Q,2), ``det_scores`` (N,Q), ``det_labels`` (N,Q)) -> one mapping per
    sample of ``samples`` (matched by token), every query kept: the devkit ranks by score."""
    tokens = [str(t) for t in np.asarray(predictions_file["token"])]
    row = {t: i for i, t in enumerate(tokens)}
    out = []
    for sample in samples:
        if sample.token not in row:
            raise ValueError(f"predictions hold no frame with token {sample.token!r}; predict over the same split")
        i = row[sample.token]
        out.append({"boxes": predictions_file["det_boxes"][i], "scores": predictions_file["det_scores"][i],
                    "labels": predictions_file["det_labels"][i], "velocities": predictions_file["det_velocities"][i]})
    return out


def detection_results(predictions, samples: Sequence, ego_z: float = 0.0) -> dict:
    """The results dict for ``predictions`` of ``samples``: either one mapping per sample with
    ``boxes`` (N,7), ``scores`` (N,), ``labels`` (N,) and optional ``velocities`` (N,2), ego
    frame, or a ``causalvad predict`` predictions dict (see ``per_sample_detections``)."""
    if isinstance(predictions, Mapping) and "det_boxes" in predictions:
        predictions = per_sample_detections(predictions, samples)
    if len(predictions) != len(samples):
        raise ValueError(f"detection_results: {len(predictions)} predictions for {len(samples)} samples")
    results = {}
    for pred, sample in zip(predictions, samples):
        where = f"sample {sample.token!r}"
        boxes = _array(pred.get("boxes"), "boxes", where).reshape(-1, 7)
        scores = _array(pred.get("scores"), "scores", where).reshape(-1)
        labels = _array(pred.get("labels"), "labels", where).reshape(-1).astype(np.int64)
        velocities = pred.get("velocities")
        velocities = np.zeros((len(boxes), 2)) if velocities is None else _array(velocities, "velocities", where).reshape(-1, 2)
        if not (len(boxes) == len(scores) == len(labels) == len(velocities)):
            raise ValueError(f"{where}: boxes, scores, labels and velocities differ in length "
                             f"({len(boxes)}, {len(scores)}, {len(labels)}, {len(velocities)})")
        order = np.argsort(-scores, kind="stable")[:MAX_BOXES_PER_SAMPLE]
        to_global = ego_to_global_ours(sample.ego_pose)
        turn = float(sample.ego_pose[2]) - math.pi / 2.0
        centres = apply_2d(to_global, boxes[:, :2]) if len(boxes) else np.zeros((0, 2))
        global_velocities = velocities @ to_global[:2, :2].T
        entries = []
        for i in order:
            name = class_name(labels[i])
            entries.append({
                "sample_token": sample.token,
                "translation": [float(centres[i, 0]), float(centres[i, 1]), float(boxes[i, 2] + ego_z)],
                "size": [float(v) for v in boxes[i, 3:6]],
                "rotation": yaw_quaternion(float(boxes[i, 6]) + turn),
                "velocity": [float(v) for v in global_velocities[i]],
                "detection_name": name,
                "detection_score": float(scores[i]),
                "attribute_name": attribute_for(name, float(np.linalg.norm(velocities[i]))),
            })
        results[sample.token] = entries
    return {"meta": {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False},
            "results": results}


def detection_results_json(predictions, samples: Sequence, path, ego_z: float = 0.0) -> dict:
    """Write ``detection_results(predictions, samples)`` to ``path`` (atomically); return it."""
    results = detection_results(predictions, samples, ego_z=ego_z)
    write_json(path, results, indent=None)
    return results
