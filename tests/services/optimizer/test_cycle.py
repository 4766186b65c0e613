"""Path Optimizer cycle: the partition a corridor names, and the warm start's resets."""

from __future__ import annotations

import numpy as np

from common.frenet import ReferencePath
from common.model import Corridor, EgoFrenet, FrenetScene, Grid, Partition, RoadLimits
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.bounds.cycle import NO_PARTITION
from services.optimizer.config import OptimizerConfig
from services.optimizer.cycle import Backlog, SkipLog, WarmStart, source_partition

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROUTE = ReferencePath([[0.0, 0.0], [300.0, 0.0]])
N = 30


def part(policy: str) -> Partition:
    return Partition(lower=(), upper=(), risk=(), blocked=(), policy=policy)


PARTS = {(7, "dg-a", 1): part("own"), (5, "dg-a", 1): part("held"), (7, "dg-b", 2): part("other")}


def test_a_corridor_names_its_cycles_partition_or_the_held_one_of_its_governor():
    assert source_partition(PARTS, 7, None, "dg-a", 1, closed=False).policy == "own"
    assert source_partition(PARTS, 7, 5, "dg-a", 1, closed=False).policy == "held"
    assert source_partition(PARTS, 7, None, "dg-b", 2, closed=False).policy == "other"
    assert source_partition(PARTS, 7, None, "dg-b", 1, closed=False) is None  # another epoch: not yet here
    assert source_partition(PARTS, 8, None, "dg-a", 1, closed=False) is None


def test_a_closed_corridor_needs_no_partition():
    assert source_partition(PARTS, 9, None, "", 1, closed=True) is NO_PARTITION
    assert source_partition(PARTS, 7, None, "dg-a", 1, closed=True).policy == "own"


def _inputs(n: int = N) -> tuple[FrenetScene, Corridor]:
    scene = FrenetScene(ego=EgoFrenet(s=0.0, d=0.5, phi=0.0, speed=5.0), static=(), dynamic=(),
                        grid=Grid(0.0, 1.0, n), road=RoadLimits(-2.5, 5.25))
    s = np.arange(n, dtype=float)
    return scene, Corridor(s=s, d_lb=np.full(n, -1.5), d_ub=np.full(n, 4.0), blocked=np.zeros(n, dtype=bool))


def test_the_previous_path_warm_starts_the_next_solve_until_the_route_or_the_size_changes():
    warm = WarmStart(OptimizerConfig())
    scene, corridor = _inputs()
    warm.on_route(b"route-1")
    first = warm.plan(scene, NO_PARTITION, corridor, CAR, ROUTE, BoundsConfig())
    solver = warm.solver
    assert warm.previous is first.path and first.path is not None
    warm.on_route(b"route-1")  # the same route again: kept
    assert warm.previous is first.path
    assert warm.solver_for(CAR, N, 1.0) is solver  # the same size: the same solver, warm start kept
    assert warm.previous is first.path
    warm.on_route(b"route-2")
    assert warm.previous is None
    warm.plan(scene, NO_PARTITION, corridor, CAR, ROUTE, BoundsConfig())
    assert warm.previous is not None
    assert warm.solver_for(CAR, N + 5, 1.0) is not solver  # a new size: a new solver, no warm start
    assert warm.previous is None


def test_a_hiccup_is_planned_in_order():
    backlog = Backlog(depth=3.0, smoothing=20.0)
    # a pause left 10 corridors waiting: taken one by one, none is skipped, and the average decays after
    assert [backlog.skip(w) for w in range(9, -1, -1)] == [False] * 10
    assert backlog.mean_waiting < 3.0
    for _ in range(40):
        backlog.skip(0)
    assert backlog.mean_waiting < 0.5


def test_a_queue_that_stays_long_skips_to_the_newest_and_plans_in_order_again_when_short():
    backlog = Backlog(depth=3.0, smoothing=20.0)
    taken = [backlog.skip(12) for _ in range(20)]  # a starved node: 12 waiting at each, corridor after corridor
    assert not taken[0] and taken[-1]
    assert not backlog.skip(0)  # the newest, none behind it: planned
    # the queue short again for long enough: every corridor planned
    for _ in range(60):
        backlog.skip(0)
    assert not backlog.behind and not backlog.skip(2)


def test_skipped_corridors_are_told_at_most_once_a_period():
    log = SkipLog(period=10.0)
    assert log.skipped_one(0.0, 4.2) == "behind: 4.2 corridors waiting on average, planning only the newest (1 skipped)"
    assert log.skipped_one(3.0, 5.0) is None and log.skipped_one(9.9, 5.0) is None  # within the period: counted
    assert log.skipped_one(10.0, 3.0) == "behind: 3.0 corridors waiting on average, planning only the newest (3 skipped)"
    assert log.skipped == 0
