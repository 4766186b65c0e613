"""A CommonRoad XML file through commonroad-io's reader (2018b and 2020a files alike)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from commonroad.common.file_reader import CommonRoadFileReader

from common.scenario import ScenarioError


def read(path: str | Path) -> tuple[Any, Any]:
    """(CommonRoad scenario, planning problem set) of an XML file; ScenarioError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"{p}: cannot read (no such file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return CommonRoadFileReader(str(p)).open()
    except Exception as err:  # noqa: BLE001 — the reader raises whatever its XML and protobuf layers do
        raise ScenarioError(f"{p}: not a CommonRoad scenario ({type(err).__name__}: {err})".replace("\n", " ")) from None


def planning_problem_ids(path: str | Path) -> list[int]:
    """The ids of the file's planning problems, in order (nothing converted); ScenarioError naming the file."""
    _, problems = read(path)
    return sorted(int(i) for i in problems.planning_problem_dict)
