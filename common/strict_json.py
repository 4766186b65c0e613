"""Strict JSON for every report and `--json` output: no NaN or Infinity.

`json.dumps` writes a non-finite float as the JavaScript literals `NaN` / `Infinity`, which are not JSON: most
parsers (jq, JavaScript's JSON.parse, Go, Rust's serde_json, `jsonschema` users) reject the whole file. Here a
figure that is not a finite number (a median of nothing, a rate over no time) is written as null, a missing
figure, as a figure never computed (a goal never reached) already is; numpy scalars and arrays become plain JSON.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def finite_or_none(value: Any) -> Any:
    """`value` with every non-finite float, at any depth, replaced by None; numpy values as Python ones."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return finite_or_none(value.tolist())
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """`json.dumps` of `value` as strict JSON (`finite_or_none`, then `allow_nan=False`)."""
    return json.dumps(finite_or_none(value), allow_nan=False, **kwargs)


def write(path: str | Path, value: Any, indent: int | None = 2) -> None:
    """`value` as strict JSON into `path`, through a temporary file and a rename: a reader never sees half a file,
    so its existence can mean "done" (a run's report)."""
    path = Path(path)
    text = dumps(value, indent=indent) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
