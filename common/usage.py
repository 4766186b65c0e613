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
    """The scenario file, validated; its legal-but-unusual values as one warning line each on stderr."""
    from common.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        raise UsageError(str(err)) from None
    for warning in scenario.warnings():
        print(f"fcp: warning: {path}: {warning}", file=sys.stderr)
    return scenario
