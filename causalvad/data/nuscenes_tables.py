"""The schema check of a nuScenes root's JSON tables, before the devkit loads them.

The devkit fails on a truncated or altered table with a bare KeyError / TypeError /
JSONDecodeError; ``check_tables`` names the file, the record and the field instead.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from causalvad.data.nuscenes_layout import NuScenesDataError, require_path

_STR, _INT, _NUM, _LIST, _BOOL = (str,), (int,), (int, float), (list,), (bool,)
_TOKEN = {"token": _STR}
# The fields the devkit and the converter read, per table, and the JSON types they must have
# (``prev``/``next`` are "" at a scene's ends; ``camera_intrinsic`` is [] for non-cameras).
TABLE_FIELDS = {
    "category": {**_TOKEN, "name": _STR},
    "attribute": {**_TOKEN, "name": _STR},
    "visibility": {**_TOKEN, "level": _STR},
    "instance": {**_TOKEN, "category_token": _STR, "nbr_annotations": _INT, "first_annotation_token": _STR,
                 "last_annotation_token": _STR},
    "sensor": {**_TOKEN, "channel": _STR, "modality": _STR},
    "calibrated_sensor": {**_TOKEN, "sensor_token": _STR, "translation": _LIST, "rotation": _LIST, "camera_intrinsic": _LIST},
    "ego_pose": {**_TOKEN, "translation": _LIST, "rotation": _LIST, "timestamp": _INT},
    "log": {**_TOKEN, "location": _STR},
    "scene": {**_TOKEN, "log_token": _STR, "nbr_samples": _INT, "first_sample_token": _STR, "last_sample_token": _STR,
              "name": _STR},
    "sample": {**_TOKEN, "timestamp": _INT, "scene_token": _STR, "prev": _STR, "next": _STR},
    "sample_data": {**_TOKEN, "sample_token": _STR, "ego_pose_token": _STR, "calibrated_sensor_token": _STR,
                    "timestamp": _INT, "is_key_frame": _BOOL, "filename": _STR, "prev": _STR, "next": _STR},
    "sample_annotation": {**_TOKEN, "sample_token": _STR, "instance_token": _STR, "visibility_token": _STR,
                          "attribute_tokens": _LIST, "translation": _LIST, "size": _LIST, "rotation": _LIST,
                          "prev": _STR, "next": _STR, "num_lidar_pts": _INT, "num_radar_pts": _INT},
    "map": {**_TOKEN, "log_tokens": _LIST, "filename": _STR},
}
_VECTOR_LENGTHS = {"translation": 3, "rotation": 4, "size": 3}


def check_tables(root, version: str) -> None:
    """Raise ``NuScenesDataError`` naming the table file, the record and the field when a JSON
    table the devkit loads is unreadable, not a list of records, or has a field missing or of the
    wrong type (the devkit would fail with a bare KeyError / TypeError / JSONDecodeError)."""
    folder = Path(root) / version
    for table, fields in TABLE_FIELDS.items():
        path = folder / f"{table}.json"
        require_path(path, f"nuScenes table {table}.json", Path(root), version)
        where = f"nuScenes table {path}"
        try:
            records = json.loads(path.read_bytes().decode("utf-8"))
        except UnicodeDecodeError as e:
            raise NuScenesDataError(f"{where} is not UTF-8 text (byte {e.start}); re-download or re-export it") from None
        except json.JSONDecodeError as e:
            raise NuScenesDataError(f"{where} is not valid JSON ({e.msg} at line {e.lineno} column {e.colno}); "
                                    f"the file is truncated or altered: re-download or re-export it") from None
        if not isinstance(records, list):
            raise NuScenesDataError(f"{where}: expected a JSON list of records, got {type(records).__name__}")
        for i, record in enumerate(records):
            if not isinstance(record, dict):
                raise NuScenesDataError(f"{where}: record {i} is {type(record).__name__}; expected a JSON object")
            for field, types in fields.items():
                if field not in record:
                    raise NuScenesDataError(f"{where}: record {i} (token {record.get('token')!r}) has no field {field!r}")
                value = record[field]
                ok = isinstance(value, types) and not (types is not _BOOL and isinstance(value, bool))
                if ok and field in _VECTOR_LENGTHS:
                    ok = len(value) == _VECTOR_LENGTHS[field] and all(
                        isinstance(v, _NUM) and not isinstance(v, bool) and math.isfinite(v) for v in value)
                if not ok:
                    expected = f"a list of {_VECTOR_LENGTHS[field]} numbers" if field in _VECTOR_LENGTHS else \
                        " or ".join(t.__name__ for t in types)
                    raise NuScenesDataError(f"{where}: record {i} (token {record.get('token')!r}) field {field!r} is "
                                            f"{value!r:.60}; expected {expected}")
