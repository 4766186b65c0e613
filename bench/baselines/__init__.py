"""Baseline local path planners of the paper's Sec. IV (A*, RRT*, B-RRT*) and the registry by name.

Each is a `composition.closed_loop.LocalPlanner` with FCP's Data Processor in front, so swapping
`--planner` swaps only the local path planner: the same obstacles, the same speed planner and
controller, the same simulated world.
"""

from __future__ import annotations

from collections.abc import Callable

from bench.baselines.astar import AStarPlanner
from bench.baselines.birrtstar import BiRRTStarPlanner
from bench.baselines.rrtstar import RRTStarPlanner
from common.scenario import Scenario
from composition.closed_loop import LocalPlanner
from composition.pipeline import Planner


def _fcp(scenario: Scenario, seed: int | None, policy: str | None) -> LocalPlanner:
    return Planner.for_scenario(scenario, policy=policy)


def _astar(scenario: Scenario, seed: int | None, policy: str | None) -> LocalPlanner:
    return AStarPlanner.for_scenario(scenario)


def _rrtstar(scenario: Scenario, seed: int | None, policy: str | None) -> LocalPlanner:
    return RRTStarPlanner.for_scenario(scenario, seed=seed)


def _birrtstar(scenario: Scenario, seed: int | None, policy: str | None) -> LocalPlanner:
    return BiRRTStarPlanner.for_scenario(scenario, seed=seed)


PLANNERS: dict[str, Callable[[Scenario, int | None, str | None], LocalPlanner]] = {
    "fcp": _fcp, "astar": _astar, "rrtstar": _rrtstar, "birrtstar": _birrtstar,
}
SAMPLING = frozenset({"rrtstar", "birrtstar"})
"""Planners whose result depends on their seed."""


class UnknownPlannerError(ValueError):
    """A planner name not in the registry."""


def make_planner(name: str, scenario: Scenario, seed: int | None = None, policy: str | None = None) -> LocalPlanner:
    """The local planner `name` for the scenario; `seed` seeds a sampling planner (default: its config's),
    `policy` is FCP's decision policy."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise UnknownPlannerError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}") from None
    return factory(scenario, seed, policy)
