"""Sub-commands of `fcp`: every module of this package with a `register(sub)` adds its verbs."""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

from common.scenario import Scenario, ScenarioError, load_scenario


class CliError(Exception):
    """Bad input: printed as one line, exit code 2."""


def scenario_arg(path: str | Path) -> Scenario:
    """The scenario file, validated; its legal-but-unusual values as one warning line each on stderr."""
    try:
        scenario = load_scenario(path)
    except ScenarioError as err:
        raise CliError(str(err)) from None
    for warning in scenario.warnings():
        print(f"fcp: warning: {path}: {warning}", file=sys.stderr)
    return scenario


def registry() -> list:
    """`register` of every command module, in name order (a new verb is a new module here)."""
    out = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "register"):
            out.append(module.register)
    return out
