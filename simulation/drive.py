"""One drive of a scenario in simulated time: the loop `fcp sim` runs in process and the vehicle bridge's
`sim` backend runs over Zenoh, so both step, perceive, pace and score a scenario by the same rules.

Per control step of dt = 1/control_rate_hz: `observe()` gives the ego state, a perception frame every
1/perception.rate_hz (the noise drawn from the drive's seeded stream) and the goal's pace; the planner side
plans the frame (`planned()` keeps its statistics, side switches and figure frames) and answers with a
command; `advance(command)` logs the sample, steps the world and applies the end rules: goal.s passed; a
timed goal reached, or its region's s_max passed; then, for a CommonRoad scenario, on to its next time step
(its solution holds states at those steps only); the time limit. `report()` scores the drive.
Pure: no transport, no clock, no files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from common.metrics import ObstacleFootprint, PlannerStats, RunLog, RunReport, SideSwitches, evaluate
from common.model import Corridor, EgoState, FrenetScene, Partition, Path, PathStatus, PerceivedObject
from common.plotting import RunFrame
from common.scenario import Scenario
from simulation.config import SimConfig
from simulation.world import ActuatorCommand, World

PREVIEW_SEED_OFFSET = 0x5EED  # the preview frames' noise: a stream of its own, so the drive's is the in-process one


class DriveConfig(BaseModel):
    """How a drive is stepped and scored (the world's own model is `SimConfig`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    control_rate_hz: float = Field(50.0, gt=0, le=1000.0, description="control steps (tracker commands) per "
                                   "second of simulated time [Hz]")
    frame_period: float = Field(3.0, gt=0, description="simulated time between two figure frames [s]")
    goal_overrun: float = Field(0.0, ge=0, description="keep driving this far past goal.s (and s_max) [m]")
    prediction: Literal["cv", "recorded"] = Field("cv", description="what the Data Processor predicts the moving "
                                                  "obstacles with: cv, constant velocity from each frame; recorded, "
                                                  "the given future of an obstacle that follows given states (a "
                                                  "CommonRoad trajectory), sent with every frame [-]")
    recorded_horizon: float = Field(10.0, gt=0, le=60.0, description="how far ahead a frame carries the recorded "
                                    "futures (`prediction` recorded) [s]")


@dataclass(frozen=True)
class Frame:
    """One perception frame: its id (the cycle id of everything planned from it) and the objects seen."""

    id: int
    objects: list[PerceivedObject]


@dataclass(frozen=True)
class Step:
    """What one control step presents to the planner side: the ego at t, a frame when one is due, the pace."""

    index: int  # control steps before this one
    t: float  # [s] simulated time
    ego: EgoState
    frame: Frame | None
    pace: float  # [m/s] the speed the goal asks for now (the cruise speed without a time window)


@dataclass(frozen=True)
class Planned:
    """What one planning cycle gave, as far as the drive keeps it: for the report's statistics (`plan_ms`: the
    cycle's wall time, or perception → path latency over Zenoh) and for the figure."""

    status: PathStatus
    partition: Partition | None  # None: a closed corridor of no governor
    corridor: Corridor
    path: Path
    scene: FrenetScene
    plan_ms: float


class Drive:
    """A scenario driven step by step; deterministic for a seed and a command sequence."""

    def __init__(self, scenario: Scenario, seed: int | None = None, config: DriveConfig | None = None,
                 sim: SimConfig | None = None, planner: str = "fcp"):
        self.scenario, self.planner = scenario, planner
        self.config = config or DriveConfig()
        self.seed = scenario.seed if seed is None else seed
        self.world = World(scenario, seed=self.seed, config=sim)
        self.ref = self.world.ref
        self.rng = np.random.default_rng(self.seed)
        self._preview_rng = np.random.default_rng(self.seed + PREVIEW_SEED_OFFSET)
        self.dt = 1.0 / self.config.control_rate_hz
        self.frame_period = 1.0 / scenario.perception.rate_hz
        self.steps_per_frame = max(1, round(self.frame_period / self.dt))
        self.steps = 0
        self.finished = False
        self.log = RunLog()
        self.frames: list[RunFrame] = []
        self._switches = SideSwitches()
        self._emergency_steps = 0  # control steps commanded beyond max_decel (an emergency stop)
        self._plan_ms: list[float] = []
        self._fallbacks = 0
        self._next_figure = 0.0
        self._next_frame_id = 0
        self._step: Step | None = None  # observed, not yet advanced
        self._goal = scenario.goal.s + self.config.goal_overrun
        ego = self.world.ego_state()
        self._s = self._s_of(ego)  # the ego's s at the start of the last step advanced [m]
        # a CommonRoad solution holds the states at the scenario's time steps: once the goal is reached the drive
        # goes on to the next step, or the solution may end just before the region with no state inside it
        self._source_dt = scenario.source.dt if scenario.source is not None else None
        self._end_at: float | None = None
        self._future = self.config.recorded_horizon if self.config.prediction == "recorded" else None
        profile = scenario.road.profile
        self._road_end = profile.s[-1] if profile is not None else self.ref.length  # an open goal region ends here

    @property
    def t(self) -> float:
        """[s] simulated time."""
        return self.world.t

    @property
    def next_frame(self) -> int:
        """The id the next perception frame gets."""
        return self._next_frame_id

    @property
    def frame_due(self) -> bool:
        """The next step observed takes a perception frame."""
        return self.steps % self.steps_per_frame == 0

    def _s_of(self, ego: EgoState) -> float:
        return float(self.ref.to_frenet(np.array([ego.x, ego.y]))[0])

    # -- one step ------------------------------------------------------------------------
    def observe(self) -> Step:
        """The current step (the same one again until `advance`): the ego, a frame when due, the pace."""
        if self._step is None:
            frame = None
            if self.frame_due:
                frame = Frame(self._next_frame_id, self.world.perceive(self.rng, future=self._future))
                self._next_frame_id += 1
            # a goal with a time window sets the pace: in its region in the middle of the window
            pace = self.scenario.goal.pace(self._s, self.world.t, self.scenario.ego.cruise_speed, self._road_end)
            self._step = Step(self.steps, self.world.t, self.world.ego_state(), frame, pace)
        return self._step

    def preview(self) -> Frame:
        """A frame of the world as it stands, before the drive starts (a real-time bridge's planner warms up
        on these): its noise from a stream of its own, so the drive's frames are those `fcp sim` perceives."""
        frame = Frame(self._next_frame_id, self.world.perceive(self._preview_rng, future=self._future))
        self._next_frame_id += 1
        return frame

    def planned(self, cycle: Planned) -> None:
        """A planning cycle's outcome (the cycle of the step observed, or over Zenoh the newest path's)."""
        self._plan_ms.append(cycle.plan_ms)
        self._fallbacks += cycle.status is PathStatus.FALLBACK
        if cycle.partition is not None:
            self._switches.add(cycle.partition)
        if self.world.t >= self._next_figure - 0.5 * self.dt:  # the clock is a sum of steps: 5.99999… is 6
            self.frames.append(self._figure(cycle))
            self._next_figure += self.config.frame_period

    def advance(self, command: ActuatorCommand | None) -> None:
        """Log the step observed, run the world for dt with `command` (None: the last one is held, until the
        car's watchdog brakes), then apply the end rules. After the end the car is braked to a stand."""
        if self.finished:
            veh = self.scenario.ego.vehicle
            self.world.step(self.dt, ActuatorCommand(-veh.max_decel, self.world.car.state.steer, 0.0))
            return
        step = self.observe()
        ego = step.ego
        self._record(ego, step.frame is not None)
        self.world.step(self.dt, command, now=step.t)
        if command is not None and command.accel < -self.scenario.ego.vehicle.max_decel - 1e-9:
            self._emergency_steps += 1  # braking in the physical envelope, beyond the normal one
        self.steps += 1
        self._step = None
        self._s = self._s_of(ego)
        if self._reached_end():
            self.finished = True
            self._record(self.world.ego_state(), True)

    def _reached_end(self) -> bool:
        t, goal = self.world.t, self.scenario.goal
        if t >= self.scenario.time_limit:
            return True
        if self._end_at is not None:
            return t >= self._end_at - 1e-9
        if not goal.timed:
            reached = self._s >= self._goal
        else:
            if goal.s_max is not None and self._s > goal.s_max + self.config.goal_overrun:
                return True  # past the region
            speed = self.world.ego_state().speed
            reached = bool(goal.reached(np.array([self._s]), np.array([t]), np.array([speed]))[0])
        if not reached:
            return False
        if self._source_dt is None:
            return True
        self._end_at = math.ceil(t / self._source_dt - 1e-6) * self._source_dt
        return t >= self._end_at - 1e-9

    def _record(self, ego: EgoState, cycle_sample: bool) -> None:
        obstacles = [ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in self.world.true_obstacles()]
        self.log.add(self.world.t, ego.x, ego.y, ego.yaw, ego.speed, obstacles, cycle_sample, steer=ego.steer)

    def _figure(self, cycle: Planned) -> RunFrame:
        c, p, ref = cycle.corridor, cycle.path, self.ref
        return RunFrame(
            t=self.world.t, ego=self.world.ego_footprint(),
            obstacles=[(o.kind.value, o.footprint) for o in self.world.true_obstacles()],
            perceived=[ref.to_cartesian(o.outline[:, 0], o.outline[:, 1]) for o in cycle.scene.obstacles],
            path_xy=np.c_[p.x, p.y], lb_xy=ref.to_cartesian(c.s, c.d_lb), ub_xy=ref.to_cartesian(c.s, c.d_ub),
        )

    # -- the end ---------------------------------------------------------------------------
    def planner_stats(self) -> PlannerStats:
        return PlannerStats.of(self._plan_ms, fallbacks=int(self._fallbacks))

    def report(self, clock: str = "sim", error: str | None = None) -> RunReport:
        """The drive scored (common.metrics.evaluate); `clock` the clock it ran on, `error` why it stopped early."""
        report = evaluate(self.log, self.scenario, self.ref, self.planner, self.planner_stats())
        return report.model_copy(update={"seed": self.seed, "side_switches": self._switches.counts,
                                          "emergency_braking_steps": self._emergency_steps, "clock": clock,
                                          "error": error, "passed": report.passed and error is None,
                                          "prediction": self.config.prediction})

    @property
    def trajectory(self) -> np.ndarray:
        """(T, 2) the ego's logged positions [m]."""
        return np.c_[self.log.x, self.log.y] if self.log.t else np.zeros((0, 2))

    @property
    def states(self) -> np.ndarray:
        """(T, 6) t, x, y, yaw, speed, steer per logged sample (a CommonRoad solution's states)."""
        log = self.log
        return np.c_[log.t, log.x, log.y, log.yaw, log.speed, log.steer] if log.t else np.zeros((0, 6))
