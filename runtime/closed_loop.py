"""Closed loop in one process, in simulated time: world → planner → tracker → car.

`fcp sim` and the experiments run this; the distributed runtime composes the same cores
(pipeline stages, tracker, simulated world) across processes instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from common.frenet import ReferencePath
from common.metrics import ObstacleFootprint, PlannerStats, RunLog, RunReport, SideSwitches, evaluate
from common.model import CycleResult, EgoState, PathStatus, PerceivedObject
from common.plotting import RunFrame
from common.scenario import Scenario
from services.tracker.config import TrackerConfig
from services.tracker.core import stop_point
from services.tracker.cycle import STALE_AFTER, TrackerCycle
from services.vehicle_bridge.sim import ActuatorCommand, World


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
    control_rate_hz: float = Field(50.0, gt=0, description="tracker/command rate [Hz]")
    frame_period: float = Field(3.0, gt=0, description="simulated time between figure frames [s]")
    goal_overrun: float = Field(0.0, ge=0, description="keep driving this far past goal.s [m]")
    path_outage: PathOutage | None = Field(None, description="no path reaches the tracker within it, and the "
                                           "planner's optimizer is restarted after it (a `Restartable` planner); "
                                           "null: none")


@dataclass
class SimOutcome:
    report: RunReport
    frames: list[RunFrame] = field(default_factory=list)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # t, x, y, yaw, speed, steer per sample
    cycles: list[CycleResult] = field(default_factory=list)


def _frame(world: World, cycle: CycleResult, ref: ReferencePath, t: float) -> RunFrame:
    c, p = cycle.corridor, cycle.result.path
    perceived = [ref.to_cartesian(ob.outline[:, 0], ob.outline[:, 1]) for ob in cycle.scene.obstacles]
    return RunFrame(
        t=t, ego=world.ego_footprint(),
        obstacles=[(ob.kind.value, ob.footprint) for ob in world.true_obstacles()],
        perceived=perceived, path_xy=np.c_[p.x, p.y],
        lb_xy=ref.to_cartesian(c.s, c.d_lb), ub_xy=ref.to_cartesian(c.s, c.d_ub),
    )


def run_closed_loop(scenario: Scenario, planner: LocalPlanner, seed: int | None = None,
                    config: ClosedLoopConfig | None = None, keep_cycles: bool = False,
                    progress: Callable[[float], None] | None = None) -> SimOutcome:
    """Drive the scenario to its goal or time limit; deterministic for a given seed."""
    config = config or ClosedLoopConfig()
    seed = scenario.seed if seed is None else seed
    world = World(scenario, seed=seed)
    ref = world.ref
    vehicle = scenario.ego.vehicle
    rng = np.random.default_rng(seed)
    plan_period = 1.0 / scenario.perception.rate_hz
    # the node's stale limit past the next cycle's due time: a healthy loop never reaches it
    tracker = TrackerCycle(stale_after=STALE_AFTER + plan_period)
    tracker.configure(vehicle, TrackerConfig.for_vehicle(vehicle))
    dt = 1.0 / config.control_rate_hz
    steps_per_plan = max(1, round(plan_period / dt))

    log = RunLog()
    switches = SideSwitches()
    frames: list[RunFrame] = []
    cycles: list[CycleResult] = []
    plan_ms: list[float] = []
    fallbacks = 0
    cycle: CycleResult | None = None
    outage = config.path_outage
    was_out = False
    next_frame = 0.0
    step = 0
    goal = scenario.goal.s + config.goal_overrun
    s_now = float(ref.to_frenet(np.array([world.ego_state().x, world.ego_state().y]))[0])
    # a CommonRoad solution holds the states at the scenario's time steps: once the goal is reached, the drive
    # goes on to the next step, or the solution may end just before the region with no state inside it
    src_dt = scenario.source.dt if scenario.source is not None else None
    end_at: float | None = None
    while world.t < scenario.time_limit:
        if end_at is not None and world.t >= end_at - 1e-9:
            break
        ego = world.ego_state()
        out = outage is not None and outage.covers(world.t)
        if was_out and not out and isinstance(planner, Restartable):
            planner.restart_optimizer()
        was_out = out
        is_cycle = step % steps_per_plan == 0
        if is_cycle:
            # a goal with a time window sets the pace: in its region in the middle of the window
            pace = scenario.goal.pace(s_now, world.t, scenario.ego.cruise_speed)
            cycle = planner.step(world.perceive(rng), ego)
            plan_ms.append(cycle.timings.total)
            fallbacks += cycle.result.status == PathStatus.FALLBACK
            switches.add(cycle.partition)
            if not out:  # in an outage the stages upstream of the tracker go on, their paths lost
                tracker.on_path(cycle.result.path, world.t)
                tracker.plan(cycle.result.status, stop_point(cycle.result, cycle.corridor.first_blocked_s), ego,
                             scenario.ego.cruise_speed, cycle.scene.dynamic, cycle.scene.static, pace)
            if keep_cycles:
                cycles.append(cycle)
            if world.t >= next_frame:
                frames.append(_frame(world, cycle, ref, world.t))
                next_frame += config.frame_period
        log.add(world.t, ego.x, ego.y, ego.yaw, ego.speed,
                [ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in world.true_obstacles()], is_cycle,
                steer=ego.steer)
        command = tracker.command(ego, world.t, dt)
        world.step(dt, ActuatorCommand(command.accel, command.steer, command.speed), now=world.t)
        step += 1
        if progress and is_cycle:
            progress(world.t)
        s_now = float(ref.to_frenet(np.array([ego.x, ego.y]))[0])
        if end_at is not None:
            continue
        if not scenario.goal.timed and s_now >= goal:
            reached = True
        elif scenario.goal.timed:
            speed_now = world.ego_state().speed
            if scenario.goal.s_max is not None and s_now > scenario.goal.s_max + config.goal_overrun:
                break  # past the region
            reached = bool(scenario.goal.reached(np.array([s_now]), np.array([world.t]), np.array([speed_now]))[0])
        else:
            reached = False
        if reached:
            if src_dt is None:
                break
            end_at = math.ceil(world.t / src_dt - 1e-6) * src_dt
    ego = world.ego_state()
    log.add(world.t, ego.x, ego.y, ego.yaw, ego.speed,
            [ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in world.true_obstacles()], True, steer=ego.steer)
    stats = PlannerStats.of(plan_ms, fallbacks=int(fallbacks))
    report = evaluate(log, scenario, ref, planner.name, stats).model_copy(update={"seed": seed, "side_switches": switches.counts})
    return SimOutcome(report=report, frames=frames, trajectory=np.c_[log.x, log.y], cycles=cycles,
                      states=np.c_[log.t, log.x, log.y, log.yaw, log.speed, log.steer])
