"""Strict JSON: no NaN or Infinity in any report; a non-finite figure is null."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from common import strict_json


def strict_loads(text: str) -> object:
    """What a strict parser (jq, JSON.parse) accepts: NaN and ±Infinity are errors."""
    def refuse(literal: str) -> None:
        raise ValueError(f"not JSON: {literal}")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_figures_at_any_depth_are_null_and_numpy_values_plain():
    value = {"p50": float("nan"), "max": math.inf, "rows": [1.5, -math.inf, (np.float32(2.5), np.float64("nan"))],
             "n": np.int64(3), "ok": np.bool_(True), "arr": np.array([0.5, np.nan]), "name": "x", "none": None}
    text = strict_json.dumps(value)
    assert strict_loads(text) == {"p50": None, "max": None, "rows": [1.5, None, [2.5, None]], "n": 3, "ok": True,
                                  "arr": [0.5, None], "name": "x", "none": None}
    with pytest.raises(ValueError, match="NaN"):
        strict_loads(json.dumps(value | {"arr": None, "n": 3, "ok": True, "rows": []}))  # what json.dumps wrote


def test_write_is_atomic_and_strict(tmp_path):
    out = tmp_path / "r.json"
    strict_json.write(out, {"rate_hz": float("nan"), "count": 2})
    assert strict_loads(out.read_text()) == {"rate_hz": None, "count": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary file left


def test_write_replaces_the_file_whole(tmp_path):
    out = tmp_path / "report.json"
    out.write_text("old")
    strict_json.write(out, {"passed": True, "cycles": [1, 2]})
    assert json.loads(out.read_text()) == {"passed": True, "cycles": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]  # no temporary file left
