"""The one JSON writer (jsonfile.py): strict JSON, non-finite numbers as null with their reason."""

import json
import math

import numpy as np
import pytest

from causalvad.jsonfile import dumps, read_json, write_json


def _refuse(constant):
    raise ValueError(f"bare {constant}")


def test_non_finite_numbers_become_null_with_the_reason_beside_them(tmp_path):
    data = {"value": float("nan"), "ci": [0.5, float("inf")], "count": np.int64(3), "mean": np.float32(0.25),
            "nested": {"low": -math.inf, "fine": 1.5}, "rows": [{"x": np.float64("nan")}]}
    path = write_json(tmp_path / "out.json", data)
    text = path.read_text()
    parsed = json.loads(text, parse_constant=_refuse)
    assert parsed["value"] is None and parsed["value_null_reason"].startswith("NaN")
    assert parsed["ci"] == [0.5, None] and parsed["ci_null_reason"] == "entries [1] were +Infinity"
    assert parsed["count"] == 3 and parsed["mean"] == 0.25
    assert parsed["nested"] == {"low": None, "low_null_reason": "-Infinity", "fine": 1.5}
    assert parsed["rows"][0]["x"] is None and "x_null_reason" in parsed["rows"][0]
    assert read_json(path, "test file", "a test") == parsed
    assert text.endswith("\n") and not list(tmp_path.glob(".*.tmp"))


def test_finite_data_reads_back_unchanged_and_a_reason_already_given_is_kept():
    data = {"a": [1, 2.5, "x", None, True], "b": {"c": 0.0}}
    assert json.loads(dumps(data)) == data
    given = {"v": float("nan"), "v_null_reason": "no frames"}
    assert json.loads(dumps(given)) == {"v": None, "v_null_reason": "no frames"}


def test_something_json_cannot_hold_is_an_error_not_a_half_file(tmp_path):
    with pytest.raises(TypeError):
        write_json(tmp_path / "bad.json", {"x": object()})
    assert not (tmp_path / "bad.json").exists() and not list(tmp_path.glob(".*"))
