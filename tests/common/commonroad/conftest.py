"""The CommonRoad tests: collected only where the `[commonroad]` extra is installed (`.ci/run` runs them in
`.venv-commonroad`, since commonroad-io pins protobuf 3.20.2; the main venv leaves them out), their folder on the path
(their helpers, `commonroad_helpers`), and the small scenario most of them convert."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

EXTRA = ("commonroad", "commonroad_route_planner", "commonroad_dc")
collect_ignore_glob = [] if all(importlib.util.find_spec(m) for m in EXTRA) else ["test_*.py"]
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """`commonroad_helpers.write_scenario`'s file: a known road, obstacles and goal."""
    from commonroad_helpers import write_scenario

    path = tmp_path_factory.mktemp("cr") / "ZAM_Fcp-1_1_T-1.xml"
    write_scenario(path)
    return path
