"""Sub-commands of `fcp`: each module registers its verbs on the parser."""

from __future__ import annotations

from pathlib import Path

from common.scenario import Scenario, ScenarioError, load_scenario


class CliError(Exception):
    """Bad input: printed as one line, exit code 2."""


def scenario_arg(path: str | Path) -> Scenario:
    try:
        return load_scenario(path)
    except ScenarioError as err:
        raise CliError(str(err)) from None


def _registry():
    from cli.commands import plan, runtime, sim

    return [plan.register, sim.register, runtime.register]


REGISTRY = _registry()
