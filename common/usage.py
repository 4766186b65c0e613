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


def scenario_arg(path: str | Path) -> Scenario:
    """The scenario file, validated; its legal-but-unusual values as one warning line each on stderr.

    A `.xml` file is a CommonRoad scenario, converted (`common/commonroad.py`, the `[commonroad]` extra);
    what the conversion could not represent is one warning line each as well."""
    from common.scenario import ScenarioError, load_scenario

    try:
        if Path(path).suffix.lower() == ".xml":
            scenario, notes = convert_commonroad(path)
        else:
            scenario, notes = load_scenario(path), []
    except ScenarioError as err:
        raise UsageError(str(err)) from None
    for warning in [*notes, *scenario.warnings()]:
        print(f"fcp: warning: {path}: {warning}", file=sys.stderr)
    return scenario


def convert_commonroad(path: str | Path) -> tuple[Scenario, list[str]]:
    """A CommonRoad XML file as a scenario and the conversion's warnings; UsageError without the extra."""
    try:
        from common import commonroad
    except ImportError as err:
        raise UsageError(f"{path}: a CommonRoad scenario needs the commonroad extra "
                         f"(pip install -e \".[commonroad]\"): {err}") from None
    conversion = commonroad.convert(path)
    return conversion.scenario, conversion.warnings
