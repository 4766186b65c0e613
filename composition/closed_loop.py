"""Closed loop in one process, in simulated time: world → planner → tracker → car.

`fcp sim` and the experiments run this; the distributed runtime composes the same cores (pipeline stages,
tracker) across processes around the same drive loop (simulation/drive.py), and under the sim
clock computes the same report bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from common import heap
from common.frenet import ReferencePath
from common.metrics import RunReport
from common.model import CycleResult, EgoState, PerceivedObject
from common.plotting import RunFrame
from common.scenario import Scenario
from services.tracker.config import TrackerConfig
from services.tracker.cycle import TrackerCycle, stale_limit
from simulation.drive import Drive, DriveConfig, Planned
from simulation.world import ActuatorCommand


class LocalPlanner(Protocol):
    """A local path planner the closed loop can drive with (FCP or a baseline)."""

    name: str
    ref: ReferencePath

    def step(self, objects: Sequence[PerceivedObject], ego: EgoState) -> CycleResult: ...


@runtime_checkable
class Restartable(Protocol):
    """A planner whose path stage can be restarted, as a crashed Path Optimizer process is: its state is lost."""

    def restart_optimizer(self) -> None: ...


class PathOutage(BaseModel):
    """The paths withheld from the tracker for a while, as when the Path Optimizer dies and is restarted."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    start: float = Field(ge=0, allow_inf_nan=False, description="simulated time the last path comes before [s]")
    duration: float = Field(gt=0, allow_inf_nan=False, description="how long no path comes [s]")

    def covers(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration


class ClosedLoopConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    drive: DriveConfig = Field(DriveConfig(), description="how the drive is stepped and scored")
    path_outage: PathOutage | None = Field(None, description="no path reaches the tracker within it, and the "
                                           "planner's optimizer is restarted after it (a `Restartable` planner); "
                                           "null: none")
    optimizer_restarts: tuple[float, ...] = Field((), description="simulated times [s] at which the planner's "
                                                  "optimizer is restarted before the next frame is planned (a "
                                                  "Path Optimizer process killed with the sim clock paused)")


@dataclass
class SimOutcome:
    report: RunReport
    frames: list[RunFrame] = field(default_factory=list)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # t, x, y, yaw, speed, steer per sample
    cycles: list[CycleResult] = field(default_factory=list)


def run_closed_loop(scenario: Scenario, planner: LocalPlanner, seed: int | None = None,
                    config: ClosedLoopConfig | None = None, keep_cycles: bool = False,
                    progress: Callable[[float], None] | None = None) -> SimOutcome:
    """Drive the scenario to its end (`Drive`'s rules); deterministic for a given seed. Each frame is planned and
    its path handed to the tracker before the step's command, as the services do under the sim clock."""
    config = config or ClosedLoopConfig()
    drive = Drive(scenario, seed=seed, config=config.drive, planner=planner.name)
    vehicle = scenario.ego.vehicle
    tracker = TrackerCycle(stale_after=stale_limit(drive.frame_period))
    tracker.configure(vehicle, TrackerConfig.for_vehicle(vehicle))
    cycles: list[CycleResult] = []
    outage = config.path_outage
    was_out = False
    restarts = sorted(config.optimizer_restarts)
    heap.settle()  # the planner and the world are built: no full collection rescans them in a cycle
    while not drive.finished:
        step = drive.observe()
        out = outage is not None and outage.covers(step.t)
        restart = step.frame is not None and bool(restarts) and step.t >= restarts[0] - 1e-9
        if restart:
            restarts.pop(0)
        if (restart or (was_out and not out)) and isinstance(planner, Restartable):
            planner.restart_optimizer()
        was_out = out
        if step.frame is not None:
            cycle = planner.step(step.frame.objects, step.ego)
            drive.planned(Planned(cycle.result.status, cycle.partition, cycle.corridor, cycle.result.path,
                                  cycle.scene, cycle.timings.total))
            if not out:  # in an outage the stages upstream of the tracker go on, their paths lost
                tracker.on_path(cycle.result.path, step.t)
                # the path's stop as the optimizer publishes it (LocalPathMsg.stop_s), the tracker node's input
                tracker.plan(cycle.result.status, cycle.result.stop_s, step.ego, scenario.ego.cruise_speed, cycle.scene.dynamic, cycle.scene.static, step.pace)
            if keep_cycles:
                cycles.append(cycle)
        command = tracker.command(step.ego, step.t, drive.dt)
        drive.advance(ActuatorCommand(command.accel, command.steer, command.speed))
        if progress and step.frame is not None:
            progress(drive.t)
    return SimOutcome(report=drive.report(), frames=drive.frames, trajectory=drive.trajectory, cycles=cycles,
                      states=drive.states)
