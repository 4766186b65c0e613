"""The one composition of the FCP stage cores: DP → DG → BG → PO.

The distributed nodes call the same stage functions one per process; `fcp plan`, `fcp sim`,
`fcp replay` and the benchmarks call them through `Planner.step`, so a recorded cycle
replays to the same numbers in either runtime.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Self

from common.frenet import ReferencePath
from common.model import (
    CycleResult,
    EgoState,
    Path,
    PerceivedObject,
    RoadLimits,
    StageTimings,
)
from common.scenario import Scenario, Vehicle
from composition.config import PlannerConfig
from services.bounds.cycle import served_corridor
from services.decision import core as decision
from services.decision.cycle import SideKeeper
from services.optimizer.cycle import WarmStart
from services.optimizer.problem import PathSolver
from services.perception_proc.smoothing import FrameMemory


class Planner:
    """FCP for one route: holds the stage state that spans cycles (static tracks, sides taken, previous path)."""

    name = "fcp"

    def __init__(self, config: PlannerConfig, ego: Vehicle, ref: ReferencePath, road: RoadLimits,
                 policy: str | None = None):
        self.config = config
        self.ego = ego
        self.ref = ref
        self.road = road
        self.sides = SideKeeper(decision.make_policy(config.decision, policy), config.decision, ego)
        self.warm = WarmStart(config.optimizer)
        self.warm.solver_for(ego, config.perception.horizon, config.perception.ds)  # built now, not in cycle 1
        self.frames = FrameMemory(config.perception)

    @property
    def solver(self) -> PathSolver:
        """The Path Optimizer's solver (of the warm start)."""
        assert self.warm.solver is not None
        return self.warm.solver

    @solver.setter
    def solver(self, solver: PathSolver) -> None:
        self.warm.solver = solver

    @property
    def previous(self) -> Path | None:
        """The previous cycle's path, the next solve's warm start."""
        return self.warm.previous

    @previous.setter
    def previous(self, path: Path | None) -> None:
        self.warm.previous = path

    def restart_optimizer(self) -> None:
        """The Path Optimizer restarted (`composition.closed_loop.Restartable`): a new process has no warm start."""
        self.warm.previous = None

    @property
    def policy(self) -> decision.DecisionPolicy:
        """The decision policy (inside the governor's memory and switch rule)."""
        return self.sides.policy

    @policy.setter
    def policy(self, policy: decision.DecisionPolicy) -> None:
        """A fresh policy starts a fresh memory of sides, as a fresh planner would."""
        self.sides = SideKeeper(policy, self.config.decision, self.ego)

    @classmethod
    def for_scenario(cls, scenario: Scenario, config: PlannerConfig | None = None,
                     policy: str | None = None) -> Self:
        config = config or PlannerConfig.for_vehicle(scenario.ego.vehicle)
        ref = ReferencePath(scenario.reference_path.waypoints)
        road = scenario.road.limits()
        return cls(config, scenario.ego.vehicle, ref, road, policy)

    def step(self, objects: Sequence[PerceivedObject], ego: EgoState) -> CycleResult:
        """One planning cycle from perceived objects and the ego state."""
        t0 = time.perf_counter()
        scene = self.frames.process(objects, ego, self.ref, self.road)
        t1 = time.perf_counter()
        partition = self.sides.partition(scene, ego.stamp)
        t2 = time.perf_counter()
        corridor = served_corridor(scene, partition, self.ego, self.config.bounds)
        t3 = time.perf_counter()
        result = self.warm.plan(scene, partition, corridor, self.ego, self.ref, self.config.bounds)
        t4 = time.perf_counter()
        ms = 1e3
        return CycleResult(scene, partition, corridor, result,
                           StageTimings(perception_proc=(t1 - t0) * ms, decision=(t2 - t1) * ms, bounds=(t3 - t2) * ms,
                                        optimizer=(t4 - t3) * ms))
