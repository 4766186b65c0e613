"""The Path Optimizer across cycles: which partition belongs to a corridor, the warm start (the
solver of the current problem size and the previous path), and when the node has fallen behind for
good (`Backlog`). Pure.

The node (services/optimizer/node.py), the in-process pipeline (composition/pipeline.py) and the replay
(tools/replay.py) all use these, so the warm-start resets hold alike in each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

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
             ref: ReferencePath, bounds: BoundsConfig, clock: optimizer.Clock | None = None) -> PathResult:
        """`optimizer.plan_path` warm-started from the previous path; the result's path is the next warm start.
        `clock`: where real time rules, the clock of the call's deadline (`OptimizerConfig.time_budget`)."""
        solver = self.solver_for(ego, scene.grid.n, scene.grid.ds)
        result = optimizer.plan_path(solver, scene, partition, corridor, ref, self.previous, bounds, clock)
        self.previous = result.path
        return result


@dataclass
class Backlog:
    """Whether the node skips a corridor that newer ones wait behind (`skip`).

    Every corridor counts (a cycle without a path is one the tracker goes without), so a backlog is planned
    in order: a hiccup — the process paused, a governor starting beside it on the same cores — leaves a few
    corridors waiting, planned in turn within a few cycles. A node that cannot keep up (a starved process)
    has a queue that stays long, up to the subscription's length, and each path it plans comes that many
    plans late; a path of a frame the tracker no longer takes (tracker max_frame_age) is only a stop. So
    while the number of corridors waiting behind each one taken is, on average over the last `smoothing`
    taken, at least `depth`, a corridor a newer one waits behind is skipped: the node plans the newest.
    """

    depth: float  # corridors [-]
    smoothing: float  # corridors [-]
    mean_waiting: float = 0.0  # the exponential average of the corridors waiting behind each taken [-]

    @property
    def behind(self) -> bool:
        return self.mean_waiting >= self.depth

    def skip(self, waiting: int) -> bool:
        """For a corridor just taken with `waiting` newer ones behind it: True to skip it."""
        self.mean_waiting += (waiting - self.mean_waiting) / self.smoothing
        return waiting > 0 and self.behind


@dataclass
class SkipLog:
    """The skipped corridors told in a log line at most every `period` [s] (a starved node goes in and out)."""

    period: float  # [s]
    logged_at: float = -math.inf  # when the last line was told [s]
    skipped: int = 0  # corridors skipped since

    def skipped_one(self, now: float, mean_waiting: float) -> str | None:
        """Count a skipped corridor at `now` [s]; the line to log, when one is due."""
        self.skipped += 1
        if now - self.logged_at < self.period:
            return None
        line = f"behind: {mean_waiting:.1f} corridors waiting on average, planning only the newest ({self.skipped} skipped)"
        self.logged_at, self.skipped = now, 0
        return line
