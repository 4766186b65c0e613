"""The Path Optimizer across cycles: which partition belongs to a corridor, and the warm start (the
solver of the current problem size and the previous path). Pure.

The node (services/optimizer/node.py), the in-process pipeline (runtime/pipeline.py) and the replay
(tools/replay.py) all use these, so the warm-start resets hold alike in each.
"""

from __future__ import annotations

from collections.abc import Mapping

from common.frenet import ReferencePath
from common.model import Corridor, FrenetScene, Partition, Path, PathResult
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.bounds.cycle import NO_PARTITION
from services.optimizer import core as optimizer
from services.optimizer.config import OptimizerConfig

PartitionKey = tuple[int, str, int]
"""(cycle, governor, epoch): in a hand-over two governors publish a partition for the same cycle."""


def source_partition(partitions: Mapping[PartitionKey, Partition], cycle: int, partition_cycle: int | None,
                     governor: str, epoch: int, *, closed: bool) -> Partition | None:
    """The partition a corridor was built from, as the corridor names it: its own cycle's or the one
    bounds held (`partition_cycle`), of its governor and epoch; None while it has not arrived. A closed
    corridor (every knot blocked) needs none: the ego stops, risk terms do not matter."""
    found = partitions.get((cycle if partition_cycle is None else partition_cycle, governor, epoch))
    if found is None and closed:
        return NO_PARTITION
    return found


class WarmStart:
    """The solver for the current (ego shape, N, Δs) — built once per size — and the previous path,
    which warm-starts the next solve; the previous path is dropped on a new size or a new route."""

    def __init__(self, config: OptimizerConfig):
        self.config = config
        self.solver: optimizer.PathSolver | None = None
        self.previous: Path | None = None
        self._size: tuple[Vehicle, int, float] | None = None
        self._route: bytes | None = None

    def on_route(self, route: bytes) -> None:
        """The route in force (its waypoints' bytes): a path on another route is no warm start."""
        if route != self._route:
            self.previous = None
        self._route = route

    def solver_for(self, ego: Vehicle, n: int, ds: float) -> optimizer.PathSolver:
        """The solver for n knots Δs [m] apart (rebuilt, and the warm start dropped, when the size changes)."""
        size = (ego, n, ds)
        if self.solver is None or size != self._size:
            self.solver = optimizer.make_solver(self.config, ego, n, ds)
            self._size = size
            self.previous = None
        return self.solver

    def plan(self, scene: FrenetScene, partition: Partition, corridor: Corridor, ego: Vehicle,
             ref: ReferencePath, bounds: BoundsConfig) -> PathResult:
        """`optimizer.plan_path` warm-started from the previous path; the result's path is the next warm start."""
        solver = self.solver_for(ego, scene.grid.n, scene.grid.ds)
        result = optimizer.plan_path(solver, scene, partition, corridor, ref, self.previous, bounds)
        self.previous = result.path
        return result
