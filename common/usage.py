"""User-facing failures: the one error type the CLI and the benchmarks raise for bad input.

`UsageError` is printed as one line and exits with status 2 (`cli/main.py`); `scenario_arg`
loads a scenario the user named, its legal-but-unusual values as one warning line each.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported when used: `fcp` loads this module for every verb
    from common.scenario import Scenario


class UsageError(ValueError):
    """Bad input: printed as one line, exit code 2."""


def scenario_arg(path: str | Path, planning_problem: int | None = None) -> Scenario:
    """The scenario file, validated; its legal-but-unusual values as one warning line each on stderr.

    A `.xml` file is a CommonRoad scenario, converted (`common/commonroad/`, the `[commonroad]` extra): its
    planning problem `planning_problem`, else its first; what the conversion could not represent is one warning
    line each as well."""
    (scenario,) = scenarios_arg(path, planning_problem, every=False)
    return scenario


def scenarios_arg(path: str | Path, planning_problem: int | None = None, every: bool = True) -> list[Scenario]:
    """`scenario_arg` for every planning problem of a CommonRoad file (`every`; only the one named, if named), in id
    order; a JSON scenario file is one."""
    from common.scenario import ScenarioError, load_scenario

    if planning_problem is not None and Path(path).suffix.lower() != ".xml":
        raise UsageError(f"--planning-problem: {path} is not a CommonRoad file (.xml)")
    try:
        if Path(path).suffix.lower() == ".xml":
            converted = convert_commonroad(path, planning_problem, every)
        else:
            converted = [(load_scenario(path), [])]
    except ScenarioError as err:
        raise UsageError(str(err)) from None
    for scenario, notes in converted:
        for warning in [*notes, *scenario.warnings()]:
            print(f"fcp: warning: {path}: {warning}", file=sys.stderr)
    return [scenario for scenario, _ in converted]


def convert_commonroad(path: str | Path, planning_problem: int | None = None,
                       every: bool = False) -> list[tuple[Scenario, list[str]]]:
    """A CommonRoad XML file's planning problem (the one named; else every one with `every`, else the first) as a
    scenario with the conversion's warnings; UsageError without the extra."""
    try:
        from common import commonroad
    except ImportError as err:
        raise UsageError(f"{path}: a CommonRoad scenario needs the commonroad extra "
                         f"(pip install -e \".[commonroad]\"): {err}") from None
    conversions = commonroad.convert_all(path, planning_problem, first_only=not every and planning_problem is None)
    return [(c.scenario, c.warnings) for c in conversions]
