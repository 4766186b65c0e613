"""Run evaluation: the report of DESIGN §6 from an executed trajectory.

Safety (collision, leaving the road) is checked at every recorded sample; the comfort metrics
(delta yaw, accelerations and jerks) use the samples at the planning-cycle rate, one per cycle,
as the paper's tables do.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from common.fields import Acceleration, Jerk
from common.frenet import ReferencePath, wrap_angle
from common.geometry import box_corners, convex_distances, convex_overlaps
from common.model import Partition, Side
from common.scenario import Scenario


@dataclass(frozen=True)
class ObstacleFootprint:
    """True footprint of another road user at one instant (map frame corners [m])."""

    id: str
    kind: str
    corners: np.ndarray


@dataclass
class RunLog:
    """Executed ego trajectory with the true obstacle footprints at each sample."""

    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    obstacles: list[list[ObstacleFootprint]] = field(default_factory=list)
    cycle_sample: list[bool] = field(default_factory=list)
    steer: list[float] = field(default_factory=list)

    def add(self, t: float, x: float, y: float, yaw: float, speed: float,
            obstacles: list[ObstacleFootprint], cycle_sample: bool, steer: float = 0.0) -> None:
        self.steer.append(steer)
        self.t.append(t)
        self.x.append(x)
        self.y.append(y)
        self.yaw.append(yaw)
        self.speed.append(speed)
        self.obstacles.append(obstacles)
        self.cycle_sample.append(cycle_sample)


class ReportModel(BaseModel):
    """A block of a run report: a field it does not name is refused."""

    model_config = ConfigDict(extra="forbid")


class Metrics(ReportModel):
    max_delta_yaw: float = Field(description="largest |Δyaw| between consecutive cycle samples [rad]")
    avg_delta_yaw: float = Field(description="mean |Δyaw| between consecutive cycle samples [rad]")
    avg_path_deviation: float = Field(description="mean |d| of the ego reference point [m]")
    min_obstacle_distance: float = Field(description="smallest footprint distance to a vehicle [m]")
    avg_obstacle_distance: float = Field(description="mean footprint distance to the nearest vehicle [m]")
    acc_min: Acceleration
    acc_max: Acceleration
    jerk_min: Jerk
    jerk_max: Jerk
    ang_acc_max: float = Field(description="largest |yaw acceleration| [rad/s²]")
    ang_jerk_max: float = Field(description="largest |yaw jerk| [rad/s³]")


class PlanTimes(ReportModel):
    """How long a drive's planning cycles took (wall clock)."""

    cycles: int = Field(description="planning cycles run [-]")
    plan_ms_p50: float = Field(description="median wall time of one planning cycle [ms]")
    plan_ms_max: float = Field(description="largest wall time of one planning cycle [ms]")
    plan_ms_p99: float | None = Field(None, description="99th percentile of it [ms]; null: not measured")

    @classmethod
    def of(cls, ms: Sequence[float], **more: Any) -> Self:
        """The times of `ms` [ms] (zeros for none), with the subclass's fields in `more`."""
        x = np.asarray(ms, dtype=float)
        if not x.size:
            return cls(cycles=0, plan_ms_p50=0.0, plan_ms_max=0.0, plan_ms_p99=0.0, **more)
        return cls(cycles=int(x.size), plan_ms_p50=float(np.median(x)), plan_ms_max=float(x.max()),
                   plan_ms_p99=float(np.percentile(x, 99)), **more)


class PlannerStats(PlanTimes):
    fallbacks: int = Field(description="cycles that returned the FALLBACK path [-]")


class ServiceStats(BaseModel):
    model_config = ConfigDict(extra="allow")
    pid: int
    published: int
    received: int
    rejected: int


class CommonRoadVerdict(ReportModel):
    """CommonRoad's own checker on the run's solution file (`fcp sim --solution`)."""

    solution: str = Field(description="the solution file written")
    valid: bool = Field(description="commonroad_dc valid_solution: goal, start, no collision, on the road, feasible")
    goal_reached: bool = Field(description="the planning problem's goal reached (position, time, speed, orientation)")
    collision: bool = Field(description="a collision with an obstacle of the scenario")
    off_road: bool | None = Field(description="a collision with the lanelet network's boundary; null: not checked "
                                               "(the checker cannot build this map's boundary, see message)")
    feasible: bool = Field(description="every KS transition feasible for the vehicle type")
    cost: float | None = Field(description="the solution's cost (cost function below); null where not evaluated")
    cost_function: str = Field(description="CommonRoad cost function id")
    message: str = Field(description="the first check that failed, empty when valid")


class CollisionEvent(ReportModel):
    """The first recorded sample at which the ego's footprint touches another road user's."""

    t: float = Field(description="time since the run's first sample [s]")
    obstacle: str = Field(description="the obstacle's id")
    kind: str = Field(description="the obstacle's kind (vehicle, pedestrian, static, ...)")
    s: float = Field(description="the ego's arc length along the reference path [m]")
    d: float = Field(description="the ego's lateral offset from the reference path [m]")
    speed: float = Field(description="the ego's speed [m/s] (0: it stood, the other ran into it)")

    def describe(self) -> str:
        return (f"first collision at t={self.t:.2f} s with {self.obstacle} ({self.kind}): ego at s={self.s:.1f} m "
                f"d={self.d:+.2f} m, {self.speed:.2f} m/s")


class RunReport(ReportModel):
    scenario: str
    planner: str
    passed: bool
    collision: bool
    first_collision: CollisionEvent | None = Field(None, description="when, where and with what; null: none")
    left_road: bool
    reached_goal: bool
    completion_time: float | None = Field(description="time the ego's s passed goal.s [s]; null if never")
    duration: float = Field(0.0, description="simulated time driven, first sample to last [s]")
    metrics: Metrics
    planner_stats: PlannerStats
    services: dict[str, ServiceStats] | None = None
    seed: int | None = None
    side_switches: dict[str, int] = Field(
        default_factory=dict,
        description="per static obstacle id given a side: how often its side changed between lower and upper "
        "over the run's partitions (risk and blocked cycles in between do not count) [-]",
    )
    emergency_braking_steps: int = Field(
        0, ge=0, description="control steps whose command braked beyond the car's max_decel, within its physical "
        "limit (`Vehicle.physical_decel`): an emergency stop the normal envelope could not make [-]")
    commonroad: CommonRoadVerdict | None = Field(None, description="CommonRoad's verdict on the run's solution")
    clock: Literal["sim", "wall"] | None = Field(None, description="the clock the drive ran on: sim (simulated "
                                                 "time, each step once every stage answered: `fcp sim`, "
                                                 "`--clock sim`) or wall (real time); null: not known")
    error: str | None = Field(None, description="why the drive stopped before its end (a stage that did not "
                              "answer under the sim clock's guard); null: it ran to its end")
    prediction: Literal["cv", "recorded"] | None = Field(None, description="what the moving obstacles were "
                                                         "predicted with: cv (constant velocity) or recorded (their "
                                                         "given futures, `--prediction`); null: not known")


class ProblemSetReport(ReportModel):
    """A CommonRoad file with several planning problems driven (`fcp sim`): each problem's drive, one solution."""

    scenario: str
    passed: bool = Field(description="every drive passed")
    planning_problems: dict[str, RunReport] = Field(description="each planning problem's drive, by its id")
    commonroad: CommonRoadVerdict | None = Field(None, description="CommonRoad's verdict on the solution file "
                                                 "holding every drive")


WALL_CLOCK_FIELDS = ("planner_stats.plan_ms_p50", "planner_stats.plan_ms_p99", "planner_stats.plan_ms_max", "services",
                     "run_id", "logs", "wall_time")
"""Report fields that are not computed by the drive: wall-clock timings, service counters, the run's id and logs."""


def drive_differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The fields in which two run reports (`RunReport` as JSON, `fcp run`'s extras allowed) differ, besides
    WALL_CLOCK_FIELDS (also within each drive of a `ProblemSetReport`): "field: a != b" each, [] when both drives
    computed the same — exactly: floats compared bit for bit, as a sim-clock `fcp run` and `fcp sim` of the same
    scenario and seed give them."""

    def flat(d: dict[str, Any], prefix: str = "", drive: str = "") -> dict[str, object]:
        out: dict[str, object] = {}
        for k, v in d.items():
            name = f"{prefix}{k}"
            if name.removeprefix(drive) in WALL_CLOCK_FIELDS:
                continue
            if prefix == "planning_problems." and isinstance(v, dict):  # one drive of several (ProblemSetReport)
                out.update(flat(v, f"{name}.", f"{name}."))
                continue
            out.update(flat(v, f"{name}.", drive) if isinstance(v, dict) else {name: v})
        return out

    fa, fb = flat(a), flat(b)
    return [f"{k}: {fa.get(k)!r} != {fb.get(k)!r}" for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]


_TIME_TOLERANCE = 1e-6  # [s]


class SideSwitches:
    """Counts, per obstacle id, the changes between lower and upper in a run's partitions."""

    def __init__(self) -> None:
        self.last: dict[str, Side] = {}
        self.counts: dict[str, int] = {}

    def add(self, partition: Partition) -> None:
        for side in (Side.LOWER, Side.UPPER):
            for oid in getattr(partition, side.value):
                self.counts[oid] = self.counts.get(oid, 0) + (self.last.get(oid, side) is not side)
                self.last[oid] = side


def _finite(v: float, default: float = 0.0) -> float:
    return float(v) if np.isfinite(v) else default


def _extremes(series: np.ndarray) -> tuple[float, float]:
    return (float(series.min()), float(series.max())) if series.size else (0.0, 0.0)


def _obstacle_checks(ego: np.ndarray, obstacles: list[list[ObstacleFootprint]]
                     ) -> tuple[tuple[int, ObstacleFootprint] | None, list[float]]:
    """The first (sample, obstacle) at which the ego footprints (T, 4, 2) touch an obstacle (None: never),
    and per sample with a vehicle the footprint distance to the nearest one [m]: all (sample, obstacle)
    pairs in one batch per outline size, since a run has thousands of samples."""
    rows = [(i, ob) for i, obs in enumerate(obstacles) for ob in obs]
    nearest = np.full(len(obstacles), np.inf)
    first: tuple[int, ObstacleFootprint] | None = None
    for size in {len(ob.corners) for _, ob in rows}:
        group = [(i, ob) for i, ob in rows if len(ob.corners) == size]
        idx = np.array([i for i, _ in group], dtype=int)
        corners = np.array([ob.corners for _, ob in group], dtype=float)
        hits = np.flatnonzero(convex_overlaps(ego[idx], corners))
        if hits.size and (first is None or group[hits[0]][0] < first[0]):  # rows are in sample order
            first = group[hits[0]]
        vehicle = np.array([ob.kind == "vehicle" for _, ob in group], dtype=bool)
        if vehicle.any():
            np.minimum.at(nearest, idx[vehicle], convex_distances(ego[idx[vehicle]], corners[vehicle]))
    return first, [float(v) for v in nearest if np.isfinite(v)]


def evaluate(log: RunLog, scenario: Scenario, ref: ReferencePath, planner: str,
             planner_stats: PlannerStats) -> RunReport:
    """Score one run against the scenario (collision, road, goal) and compute the comfort metrics."""
    veh = scenario.ego.vehicle
    t = np.asarray(log.t)
    x, y, yaw, speed = (np.asarray(v) for v in (log.x, log.y, log.yaw, log.speed))
    s, d = ref.to_frenet(np.c_[x, y]) if t.size else (np.zeros(0), np.zeros(0))

    ego = box_corners(x, y, yaw, veh.length, veh.width)  # (T, 4, 2)
    cs, cd = ref.to_frenet(ego) if t.size else (np.zeros((0, 4)), np.zeros((0, 4)))
    right, left = scenario.road.limits().at(cs)  # the road's limits where each corner is along s
    left_road = bool(t.size and (np.any(cd < right) or np.any(cd > left)))
    hit, nearest = _obstacle_checks(ego, log.obstacles)
    collision = hit is not None
    first_collision = None if hit is None else CollisionEvent(
        t=float(t[hit[0]] - t[0]), obstacle=hit[1].id, kind=hit[1].kind, s=float(s[hit[0]]), d=float(d[hit[0]]),
        speed=float(speed[hit[0]]))

    reached = np.flatnonzero(scenario.goal.reached(s, t - t[0], speed) if t.size else np.zeros(0, dtype=bool))
    completion = float(t[reached[0]] - t[0]) if reached.size else None
    # the simulated clock is a sum of control steps: a goal reached at the limit may read 45.000000000001 s
    reached_goal = completion is not None and completion <= scenario.time_limit + _TIME_TOLERANCE

    cyc = np.asarray(log.cycle_sample, dtype=bool)
    tc, yc, vc = t[cyc], np.unwrap(yaw[cyc]) if cyc.any() else yaw[cyc], speed[cyc]
    dyaw = np.abs(wrap_angle(np.diff(yc))) if yc.size > 1 else np.zeros(0)
    dt = np.diff(tc) if tc.size > 1 else np.zeros(0)
    ok = dt > 1e-9
    acc = np.diff(vc)[ok] / dt[ok] if dt.size else np.zeros(0)
    yaw_rate = np.diff(yc)[ok] / dt[ok] if dt.size else np.zeros(0)
    mid = 0.5 * (tc[1:] + tc[:-1])[ok] if dt.size else np.zeros(0)

    def deriv(v: np.ndarray, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if v.size < 2:
            return np.zeros(0), np.zeros(0)
        h = np.diff(tt)
        return np.diff(v) / h, 0.5 * (tt[1:] + tt[:-1])

    jerk, _ = deriv(acc, mid)
    ang_acc, mid2 = deriv(yaw_rate, mid)
    ang_jerk, _ = deriv(ang_acc, mid2)
    acc_min, acc_max = _extremes(acc)
    jerk_min, jerk_max = _extremes(jerk)

    metrics = Metrics(
        max_delta_yaw=_finite(dyaw.max()) if dyaw.size else 0.0,
        avg_delta_yaw=_finite(dyaw.mean()) if dyaw.size else 0.0,
        avg_path_deviation=_finite(np.abs(d).mean()) if d.size else 0.0,
        min_obstacle_distance=_finite(min(nearest)) if nearest else 0.0,
        avg_obstacle_distance=_finite(float(np.mean(nearest))) if nearest else 0.0,
        acc_min=acc_min, acc_max=acc_max, jerk_min=jerk_min, jerk_max=jerk_max,
        ang_acc_max=float(np.abs(ang_acc).max()) if ang_acc.size else 0.0,
        ang_jerk_max=float(np.abs(ang_jerk).max()) if ang_jerk.size else 0.0,
    )
    return RunReport(
        scenario=scenario.name, planner=planner,
        passed=bool(reached_goal and not collision and not left_road),
        collision=collision, first_collision=first_collision, left_road=left_road, reached_goal=bool(reached_goal),
        completion_time=completion, duration=float(t[-1] - t[0]) if t.size else 0.0, metrics=metrics,
        planner_stats=planner_stats, seed=scenario.seed,
    )
