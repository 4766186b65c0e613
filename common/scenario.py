"""Scenario files (`fcp-scenario/2`, and `fcp-scenario/1` as before): the pydantic model of `scenario.schema.json`.

Field names and defaults follow the schema exactly. SI units, radians; Frenet d is
positive to the left of the reference path.

Version 2 adds what real roads need (CommonRoad scenarios convert to it, `common/commonroad.py`):
road limits varying along s (`road.profile`), obstacles following given states over time
(`motion.type = "trajectory"`), a goal region along s with a time window and a speed interval
(`goal.s_max`, `goal.time`, `goal.speed`) and where the scenario came from (`source`). A
`fcp-scenario/1` file loads unchanged; using a version-2 field in one names the field.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.model import Array, RoadLimits

FORMAT = "fcp-scenario/2"
FORMATS = ("fcp-scenario/1", FORMAT)  # every version that loads
FULL_SIZE_LENGTH = 4.5  # [m] the car every length default is tuned for


# A timed goal's pace (`Goal.pace`)
REGION_MARGIN = 2.0  # [m] inside the region's ends the pace aims the car (at most a quarter of the region)
WINDOW_MARGIN = 0.5  # [s] after the window opens the pace aims the car into the region (at most a quarter of it)
PACE_FLOOR = 0.5  # [-] of the cruise speed: an early car waits for its window no slower than this
PACE_DECEL = 1.0  # [m/s²] the pace comes down to a speed interval's top by the region at this, in comfort
PACE_MIN = 1e-3  # [m/s] the least pace: a stand, to the tracker a positive speed


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming file and field."""


class _Model(BaseModel):
    # NaN and ±Infinity are never a position, size or rate: every float field refuses them
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# Ranges shared by the fields below: a map of ±1000 km; a route up to 20 km (the reference path
# is sampled every 1 cm when it is built); sizes from a 1/10-scale car to a 30 m articulated bus;
# speeds up to 100 m/s; angles within one turn either way.
MAX_COORD = 1.0e6  # [m]
MAX_ROUTE = 2.0e4  # [m]
MAX_WAYPOINTS = 100_000
MAX_OBSTACLES = 10_000
MIN_SPACING = 1.0e-3  # [m] between consecutive waypoints: closer ones make the spline ill-conditioned
MAX_SPEED = 100.0  # [m/s]
MAX_LATERAL = 1000.0  # [m] |d| of anything placed in the Frenet frame
TURN = 2.0 * np.pi  # [rad]
Coordinate = Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD)]
ONE_LINE = r"^[^\r\n]*$"  # a name or id is printed inside one-line messages


class ReferencePathSpec(_Model):
    waypoints: list[tuple[Coordinate, Coordinate]] = Field(
        min_length=2, max_length=MAX_WAYPOINTS,
        description=f"global route as [x, y] map-frame points [m]: 2 to {MAX_WAYPOINTS} points, each "
                    f"coordinate within ±{MAX_COORD:g} m, consecutive points at least {MIN_SPACING:g} m "
                    f"apart, the polyline at most {MAX_ROUTE:g} m long",
    )

    @model_validator(mode="after")
    def _spans_a_length(self) -> ReferencePathSpec:
        step = np.linalg.norm(np.diff(np.asarray(self.waypoints, dtype=float), axis=0), axis=1)
        close = np.flatnonzero(step < MIN_SPACING)
        if len(close):
            i = int(close[0])
            raise ValueError(f"waypoints {i} and {i + 1} coincide (closer than {MIN_SPACING:g} m); "
                             "the route must span a positive length")
        if step.sum() > MAX_ROUTE:
            raise ValueError(f"the route is {step.sum():.0f} m long, at most {MAX_ROUTE:g} m")
        return self

    @property
    def length(self) -> float:
        """Length of the waypoint polyline [m]; the spline through the points is at least as long."""
        return float(np.linalg.norm(np.diff(np.asarray(self.waypoints, dtype=float), axis=0), axis=1).sum())


Lateral = Annotated[float, Field(ge=-100.0, le=100.0)]


class RoadProfile(_Model):
    """Road limits that vary along s: linear between rows, held beyond the first and last (version 2)."""

    s: list[Annotated[float, Field(ge=-MAX_ROUTE, le=2 * MAX_ROUTE)]] = Field(
        min_length=1, max_length=MAX_WAYPOINTS,
        description=f"stations along the reference path [m], strictly increasing, within -{MAX_ROUTE:g} to "
                    f"{2 * MAX_ROUTE:g}, 1 to {MAX_WAYPOINTS} rows")
    right: list[Lateral] = Field(description="lowest drivable d at each station [m], within ±100")
    left: list[Lateral] = Field(description="highest drivable d at each station [m], within ±100, above right")

    @model_validator(mode="after")
    def _rows(self) -> RoadProfile:
        if not len(self.s) == len(self.right) == len(self.left):
            raise ValueError(f"s, right and left need one value per row ({len(self.s)}, {len(self.right)}, "
                             f"{len(self.left)} given)")
        bad = np.flatnonzero(np.diff(self.s) <= 0.0)
        if bad.size:
            raise ValueError(f"s must increase strictly (row {int(bad[0]) + 1})")
        narrow = np.flatnonzero(np.asarray(self.right) >= np.asarray(self.left))
        if narrow.size:
            raise ValueError(f"row {int(narrow[0])}: right must be below left")
        return self


class Road(_Model):
    right_limit: float = Field(ge=-100.0, le=100.0, description="lowest drivable d [m], within ±100; with a "
                                                                 "profile, at most its lowest right value")
    left_limit: float = Field(ge=-100.0, le=100.0, description="highest drivable d [m], within ±100; with a "
                                                                "profile, at least its highest left value")
    lane_width: float = Field(3.5, ge=0.05, le=20.0, description="width of one lane [m], 0.05 to 20")
    profile: RoadProfile | None = Field(None, description="limits varying along s [m] (version 2); "
                                                          "right_limit/left_limit are then its envelope")

    @model_validator(mode="after")
    def _ordered(self) -> Road:
        if self.right_limit >= self.left_limit:
            raise ValueError("right_limit must be below left_limit")
        p = self.profile
        if p is not None and (min(p.right) < self.right_limit or max(p.left) > self.left_limit):
            raise ValueError(f"profile reaches [{min(p.right):g}, {max(p.left):g}] m, beyond right_limit/left_limit "
                             f"[{self.right_limit:g}, {self.left_limit:g}] m")
        return self

    def limits(self) -> RoadLimits:
        """The planner's road limits (varying along s with a profile)."""
        if self.profile is None:
            return RoadLimits(right=self.right_limit, left=self.left_limit)
        return RoadLimits(right=self.right_limit, left=self.left_limit,
                          profile=tuple(zip(self.profile.s, self.profile.right, self.profile.left, strict=True)))


class FrenetPose(_Model):
    s: float = Field(ge=-MAX_ROUTE, le=2 * MAX_ROUTE,
                     description=f"along the reference path [m], -{MAX_ROUTE:g} to {2 * MAX_ROUTE:g}")
    d: float = Field(ge=-MAX_LATERAL, le=MAX_LATERAL,
                     description=f"lateral, left positive [m], within ±{MAX_LATERAL:g}")
    heading: float = Field(0.0, ge=-TURN, le=TURN, description="relative to the path tangent [rad], within ±2π")


class FrenetState(FrenetPose):
    speed: float = Field(0.0, ge=0, le=MAX_SPEED, description=f"[m/s], 0 to {MAX_SPEED:g}")


class Vehicle(_Model):
    """The one vehicle type: the scenario's `ego.vehicle`, the planner's ego geometry and limits, and the
    kinematic bicycle's relations (`common.messages.VehicleParams` is its wire form)."""

    length: float = Field(4.5, ge=0.1, le=30.0, description="body length [m], 0.1 to 30")
    width: float = Field(1.8, ge=0.05, le=5.0, description="body width [m], 0.05 to 5")
    lf: float = Field(1.1, gt=0, le=30.0, description="centre of mass to front axle ℓf [m], ℓf + ℓr < length")
    lr: float = Field(1.7, gt=0, le=30.0, description="centre of mass to rear axle ℓr [m], ℓf + ℓr < length")
    max_steer: float = Field(0.6, ge=0.01, le=1.2, description="steering angle limit |δ| [rad], 0.01 to 1.2")
    max_speed: float = Field(15.0, ge=0.05, le=MAX_SPEED, description=f"[m/s], 0.05 to {MAX_SPEED:g}")
    max_accel: float = Field(2.0, ge=0.01, le=20.0, description="[m/s²], 0.01 to 20")
    max_decel: float = Field(4.0, ge=0.01, le=20.0, description="[m/s²], positive, 0.01 to 20")

    @model_validator(mode="after")
    def _axles_inside(self) -> Vehicle:
        if self.lf + self.lr >= self.length:
            raise ValueError(f"the wheelbase lf + lr = {self.lf + self.lr:g} m must be shorter than "
                             f"length {self.length:g} m")
        return self

    @property
    def wheelbase(self) -> float:
        """ℓf + ℓr [m]."""
        return self.lf + self.lr

    @property
    def scale(self) -> float:
        """Size against the 4.5 m car the planner defaults are tuned for; 1 within ±20 % [-]."""
        k = self.length / FULL_SIZE_LENGTH
        return 1.0 if abs(k - 1.0) < 0.2 else k

    @property
    def max_curvature(self) -> float:
        """Curvature limit tan(δmax)/(ℓf+ℓr) [1/m]."""
        return float(np.tan(self.max_steer) / self.wheelbase)

    @property
    def slip_ratio(self) -> float:
        """ℓr/(ℓf+ℓr): the space-domain input u = ℓr/(ℓf+ℓr)·δ [-]."""
        return self.lr / self.wheelbase

    @property
    def u_max(self) -> float:
        """Input limit u_max = ℓr/(ℓf+ℓr)·δ_max [rad]."""
        return self.slip_ratio * self.max_steer

    def slip_angle(self, steer: float) -> float:
        """Kinematic-bicycle slip angle at the centre of mass β = atan(ℓr/(ℓf+ℓr)·tan δ) [rad] for steering δ [rad]."""
        return math.atan(self.slip_ratio * math.tan(steer))


class Ego(_Model):
    start: FrenetState
    vehicle: Vehicle = Vehicle()
    cruise_speed: float = Field(8.0, gt=0, le=MAX_SPEED,
                                description=f"desired speed along the route [m/s], > 0 to {MAX_SPEED:g}")


class Pose(_Model):
    x: Coordinate = Field(description=f"[m], within ±{MAX_COORD:g}")
    y: Coordinate = Field(description=f"[m], within ±{MAX_COORD:g}")
    yaw: float = Field(0.0, ge=-TURN, le=TURN, description="[rad], within ±2π")


class ConstantVelocity(_Model):
    type: Literal["constant_velocity"]
    speed: float = Field(ge=-MAX_SPEED, le=MAX_SPEED,
                         description=f"along the obstacle's own heading [m/s], within ±{MAX_SPEED:g}")


class FollowLane(_Model):
    type: Literal["follow_lane"]
    speed: float = Field(ge=0, le=MAX_SPEED,
                         description=f"along the reference path at constant d [m/s], 0 to {MAX_SPEED:g}")


class TrajectoryState(_Model):
    t: float = Field(ge=0, le=3600.0, description="time [s] of simulated time, 0 to 3600")
    x: Coordinate = Field(description=f"centre [m], within ±{MAX_COORD:g}")
    y: Coordinate = Field(description=f"centre [m], within ±{MAX_COORD:g}")
    yaw: float = Field(ge=-TURN, le=TURN, description="[rad], within ±2π")
    speed: float = Field(0.0, ge=-MAX_SPEED, le=MAX_SPEED, description=f"along yaw [m/s], within ±{MAX_SPEED:g}")


class Trajectory(_Model):
    """Given states over time (CommonRoad's dynamic obstacles), linear between states (version 2).

    The obstacle is in the scene from the first state's time to the last one's; `pose` is ignored."""

    type: Literal["trajectory"]
    states: list[TrajectoryState] = Field(min_length=1, max_length=MAX_WAYPOINTS,
                                          description=f"1 to {MAX_WAYPOINTS} states, t strictly increasing [s]")
    vanish: bool = Field(True, description="true: gone after the last state (CommonRoad's rule); "
                                           "false: stays at it [-]")

    @model_validator(mode="after")
    def _increasing(self) -> Trajectory:
        t = np.array([s.t for s in self.states])
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            raise ValueError(f"states.{int(bad[0]) + 1}.t must be after the state before it")
        return self

    def at(self, t: float) -> TrajectoryState | None:
        """The interpolated state at time t [s]; None while the obstacle is not in the scene."""
        st = self.states
        if t < st[0].t - 1e-9 or (self.vanish and t > st[-1].t + 1e-9):
            return None
        if t >= st[-1].t:
            return st[-1]
        times = [s.t for s in st]
        i = max(0, int(np.searchsorted(times, t, side="right")) - 1)
        a, b = st[i], st[i + 1]
        w = (t - a.t) / (b.t - a.t)
        dyaw = float((b.yaw - a.yaw + np.pi) % TURN - np.pi)
        return TrajectoryState(t=t, x=a.x + w * (b.x - a.x), y=a.y + w * (b.y - a.y), yaw=a.yaw + w * dyaw,
                               speed=a.speed + w * (b.speed - a.speed))

    def future(self, t: float, horizon: float) -> NDArray[np.float64] | None:
        """The given centre positions from time t [s] on for `horizon` [s]: rows (τ [s] after t, x, y [m]), the
        state at t first, then every given state within the horizon, then the one at t + horizon where the
        trajectory goes on (between the rows the obstacle moves linearly, as `at` has it); the last state held
        without `vanish`. None while the obstacle is not in the scene."""
        now = self.at(t)
        if now is None:
            return None
        rows = [(0.0, now.x, now.y)]
        rows += [(st.t - t, st.x, st.y) for st in self.states if t + 1e-9 < st.t < t + horizon - 1e-9]
        end = self.at(t + horizon)
        if end is not None and horizon > 1e-9:
            rows.append((horizon, end.x, end.y))
        out = np.array(rows, dtype=np.float64)
        out.flags.writeable = False
        return out


Motion = Annotated[ConstantVelocity | FollowLane | Trajectory, Field(discriminator="type")]

_DEFAULT_SIZE = {"vehicle": (4.5, 1.8), "pedestrian": (0.5, 0.5)}


class Obstacle(_Model):
    id: str = Field(min_length=1, max_length=200, pattern=ONE_LINE,
                    description="unique in the scenario, 1 to 200 characters on one line")
    kind: Literal["vehicle", "pedestrian"]
    pose: Pose | None = None
    frenet: FrenetPose | None = None
    length: float | None = Field(None, ge=0.01, le=500.0, description="[m], 0.01 to 500 (a static obstacle "
                                 "may be a long one); vehicles 4.5, pedestrians 0.5")
    width: float | None = Field(None, ge=0.01, le=100.0,
                                description="[m], 0.01 to 100; vehicles 1.8, pedestrians 0.5")
    motion: Motion | None = None

    @model_validator(mode="after")
    def _one_position(self) -> Obstacle:
        if (self.pose is None) == (self.frenet is None):
            raise ValueError("exactly one of 'pose' and 'frenet' is required")
        return self

    @property
    def size(self) -> tuple[float, float]:
        """(length, width) [m], the kind's default where not given."""
        dl, dw = _DEFAULT_SIZE[self.kind]
        return (self.length or dl, self.width or dw)

    @property
    def speed(self) -> float:
        """Speed of its motion (a trajectory's first state's), 0 when static [m/s]."""
        if self.motion is None:
            return 0.0
        if isinstance(self.motion, Trajectory):
            return abs(self.motion.states[0].speed)
        return abs(self.motion.speed)


class Perception(_Model):
    rate_hz: float = Field(10.0, ge=0.1, le=100.0, description="planning/perception rate [Hz], 0.1 to 100")
    range: float = Field(100.0, ge=0.1, le=2000.0, description="perception range [m], 0.1 to 2000")
    position_noise_std: float = Field(0.0, ge=0, le=10.0, description="position noise σ [m], 0 to 10")
    heading_noise_std: float = Field(0.0, ge=0, le=np.pi, description="heading noise σ [rad], 0 to π")


class Randomize(_Model):
    ids: list[str] | None = Field(None, description="obstacles to move (default: all)")
    s: float = Field(0.0, ge=0, le=MAX_ROUTE, description=f"full width of the uniform s range [m], 0 to {MAX_ROUTE:g}")
    d: float = Field(0.0, ge=0, le=100.0, description="full width of the uniform d range [m], 0 to 100")
    heading: float = Field(0.0, ge=0, le=TURN, description="full width of the uniform heading range [rad], 0 to 2π")


class Interval(_Model):
    lo: float = Field(ge=0, le=3600.0, description="lower end, 0 to 3600 (s for a time, m/s for a speed)")
    hi: float = Field(ge=0, le=3600.0, description="upper end, at least lo, at most 3600")

    @model_validator(mode="after")
    def _ordered(self) -> Interval:
        if self.hi < self.lo:
            raise ValueError(f"hi {self.hi:g} is below lo {self.lo:g}")
        return self

    def __contains__(self, v: float) -> bool:
        return self.lo - 1e-9 <= v <= self.hi + 1e-9


class Goal(_Model):
    s: float = Field(description="the run succeeds when the ego's s passes this [m]; ahead of the start, "
                                 "at most the route's length")
    s_max: float | None = Field(None, description="end of the goal region along s [m], above s (version 2; "
                                                  "default: no end)")
    time: Interval | None = Field(None, description="the ego must be in the region within this window [s] of "
                                                    "simulated time (version 2)")
    speed: Interval | None = Field(None, description="and at a speed within this interval [m/s] (version 2)")

    @model_validator(mode="after")
    def _region(self) -> Goal:
        if self.s_max is not None and self.s_max <= self.s:
            raise ValueError(f"s_max {self.s_max:g} m must be above s {self.s:g} m")
        return self

    @property
    def timed(self) -> bool:
        """True when the goal has a region end, a time window or a speed interval (more than passing s)."""
        return self.s_max is not None or self.time is not None or self.speed is not None

    def reached(self, s: Array, t: Array, speed: Array) -> NDArray[np.bool_]:
        """Per sample: the ego's s [m] in the region, t [s] in the window and speed [m/s] in the interval."""
        s, t, speed = (np.asarray(v, dtype=float) for v in (s, t, speed))
        ok = s >= self.s
        if self.s_max is not None:
            ok &= s <= self.s_max
        if self.time is not None:
            ok &= (t >= self.time.lo - 1e-9) & (t <= self.time.hi + 1e-9)
        if self.speed is not None:
            ok &= (speed >= self.speed.lo - 1e-9) & (speed <= self.speed.hi + 1e-9)
        return ok

    def pace(self, s: float, t: float, cruise: float, road_end: float = math.inf) -> float:
        """The speed to drive at [m/s] from s [m] at time t [s]: cruise, unless cruising would take the car past the
        region (`REGION_MARGIN` short of its end; an open region ends at `road_end` [m], the route's end) before
        shortly after the window opens (`WINDOW_MARGIN`): then the fastest speed that does not. Recomputed every
        step, so it needs no margin for the car's own lag.

        - No stop the goal does not ask for: an early car slows to at least `PACE_FLOOR` of cruise (it may then
          pass the region before the window opens, a missed goal rather than a car standing in a travel lane
          with recorded traffic behind it), unless the speed interval itself asks for less;
        - once the window is open and the car short of the region, fast enough to be in it before the window
          closes (by 5 %), above cruise if need be;
        - the speed interval: at least its lower end, and its upper end by the region, come down to at
          `PACE_DECEL` (a goal at rest is a stop inside the region).
        """
        v = cruise
        if self.time is not None:
            end = min(self.s_max if self.s_max is not None else math.inf, road_end)
            margin = min(REGION_MARGIN, 0.25 * (end - self.s)) if math.isfinite(end) else REGION_MARGIN
            due = self.time.lo + min(WINDOW_MARGIN, 0.25 * (self.time.hi - self.time.lo))
            if t < due:  # an early car: still short of the region's far end when the window opens
                v = min(cruise, max((end - margin - s) / (due - t), PACE_FLOOR * cruise))
            if s < self.s and t < self.time.hi:
                v = max(v, 1.05 * (self.s - s) / (self.time.hi - t))
        if self.speed is not None:
            v = max(v, self.speed.lo)
            entry = self.s + (min(REGION_MARGIN, 0.5 * (self.s_max - self.s)) if self.s_max is not None else 0.0)
            v = min(v, math.sqrt(self.speed.hi ** 2 + 2.0 * PACE_DECEL * max(entry - s, 0.0)))
        # a goal at rest is PACE_MIN: the tracker's speed planning divides by the speed it is asked for
        return max(v, PACE_MIN)


class Source(_Model):
    """Where a converted scenario came from (version 2): enough to write a solution for it."""

    format: Literal["commonroad"]
    file: str = Field(min_length=1, max_length=4096, description="the CommonRoad XML file, as given")
    benchmark_id: str = Field(max_length=200, pattern=ONE_LINE, description="the scenario's id")
    planning_problem_id: int = Field(ge=0, description="the planning problem driven [-]")
    dt: float = Field(gt=0, le=10.0, description="the scenario's time step [s], > 0 to 10")
    vehicle_type: int = Field(ge=1, le=4, description="CommonRoad vehicle type id: 1 Ford Escort, 2 BMW 320i, "
                                                      "3 VW Vanagon, 4 semi-trailer truck [-]")
    steer_rate_max: float | None = Field(None, gt=0, le=10.0, description="the vehicle type's steering-rate limit "
                                         "|δ̇| [rad/s], > 0 to 10: the simulated car keeps to it")
    initial_time_step: int = Field(0, ge=0, le=10**7, description="the planning problem's initial time step, t = 0 "
                                   "of the drive (its solution's first state) [-]")


class Scenario(_Model):
    format: Literal["fcp-scenario/1", "fcp-scenario/2"] = Field(description="the file's version")
    name: str = Field(min_length=1, max_length=200, pattern=ONE_LINE, description="1 to 200 characters on one line")
    description: str = ""
    reference_path: ReferencePathSpec
    road: Road
    ego: Ego
    obstacles: list[Obstacle] = Field(max_length=MAX_OBSTACLES, description=f"0 to {MAX_OBSTACLES} road users")
    perception: Perception = Perception()
    randomize: Randomize | None = None
    goal: Goal
    time_limit: float = Field(60.0, ge=0.01, le=3600.0, description="[s] of simulated time, 0.01 to 3600")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="perception-noise seed, 0 to 2⁶³−1")
    source: Source | None = Field(None, description="where a converted scenario came from (version 2)")

    @model_validator(mode="after")
    def _version(self) -> Scenario:
        if self.format != "fcp-scenario/1":
            return self
        used = [name for name, present in (
            ("road.profile", self.road.profile is not None),
            ("goal.s_max", self.goal.s_max is not None), ("goal.time", self.goal.time is not None),
            ("goal.speed", self.goal.speed is not None), ("source", self.source is not None),
        ) if present]
        used += [f"obstacles.{i}.motion" for i, o in enumerate(self.obstacles) if isinstance(o.motion, Trajectory)]
        if used:
            raise ValueError(f"{used[0]}: needs format {FORMAT!r} (the file says 'fcp-scenario/1')")
        return self

    @model_validator(mode="after")
    def _unique_ids(self) -> Scenario:
        dup = sorted(i for i, n in Counter(o.id for o in self.obstacles).items() if n > 1)
        if dup:
            raise ValueError(f"duplicate obstacle ids {dup}")
        return self

    @model_validator(mode="after")
    def _ego_and_goal_on_the_route(self) -> Scenario:
        # The polyline length is a lower bound of the spline's: a start or goal within it is on the route.
        length, start, road = self.reference_path.length, self.ego.start, self.road
        if not 0.0 <= start.s <= length:
            raise ValueError(f"ego.start.s = {start.s:g} m is outside the reference path's s-range [0, {length:.2f}] m")
        if not road.right_limit <= start.d <= road.left_limit:
            raise ValueError(f"ego.start.d = {start.d:g} m is off the road [{road.right_limit:g}, {road.left_limit:g}] m")
        if road.left_limit - road.right_limit < self.ego.vehicle.width:
            raise ValueError(f"road: {road.left_limit - road.right_limit:g} m wide, narrower than the ego "
                             f"({self.ego.vehicle.width:g} m)")
        if not start.s < self.goal.s <= length:
            raise ValueError(f"goal.s = {self.goal.s:g} m must be ahead of the start ({start.s:g} m) and on the "
                             f"route (at most {length:.2f} m)")
        right, left = road.limits().at(np.array([start.s]))
        if not right[0] <= start.d <= left[0]:
            raise ValueError(f"ego.start.d = {start.d:g} m is off the road's profile at s = {start.s:g} m "
                             f"[{right[0]:g}, {left[0]:g}] m")
        return self

    def warnings(self) -> list[str]:
        """Legal but unusual values, one line each naming the field (empty when nothing is odd)."""
        out: list[str] = []
        ego, road, veh = self.ego.start, self.road, self.ego.vehicle
        half = 0.5 * veh.width
        right, left = (float(v[0]) for v in road.limits().at(np.array([ego.s])))
        if ego.d - half < right or ego.d + half > left:
            out.append(f"ego.start.d: the ego ({veh.width:g} m wide at d = {ego.d:g} m) overhangs the road "
                       f"[{right:g}, {left:g}] m")
        if abs((ego.heading + np.pi) % TURN - np.pi) > 0.5 * np.pi:
            out.append(f"ego.start.heading: {ego.heading:g} rad faces against the route")
        if ego.speed > veh.max_speed:
            out.append(f"ego.start.speed: {ego.speed:g} m/s is above ego.vehicle.max_speed {veh.max_speed:g} m/s")
        if self.ego.cruise_speed > veh.max_speed:
            out.append(f"ego.cruise_speed: {self.ego.cruise_speed:g} m/s is above ego.vehicle.max_speed "
                       f"{veh.max_speed:g} m/s (the planner keeps to the limit)")
        if veh.width > veh.length:
            out.append(f"ego.vehicle.width: {veh.width:g} m is more than its length {veh.length:g} m")
        if not 0.8 * veh.width <= road.lane_width <= 5.0 * veh.width:
            out.append(f"road.lane_width: {road.lane_width:g} m for a {veh.width:g} m wide ego")
        reach = self.reference_path.length
        for i, o in enumerate(self.obstacles):
            if o.frenet is not None and not -self.perception.range <= o.frenet.s <= reach + self.perception.range:
                out.append(f"obstacles.{i}.frenet.s: {o.id!r} at s = {o.frenet.s:g} m is far beyond the route")
        if self.randomize is not None and self.randomize.ids is not None:
            unknown = sorted(set(self.randomize.ids) - {o.id for o in self.obstacles})
            if unknown:
                out.append(f"randomize.ids: no obstacle {unknown} to move")
        if self.perception.rate_hz < 1.0:
            out.append(f"perception.rate_hz: {self.perception.rate_hz:g} Hz plans less than once a second")
        if self.time_limit * self.perception.rate_hz < 1.0:
            out.append(f"time_limit: {self.time_limit:g} s is shorter than one planning period")
        return out

    def randomized(self, rng: np.random.Generator) -> Scenario:
        """One Monte Carlo trial: uniform offsets (full widths) on the listed obstacles.

        Only Frenet-placed obstacles are moved; a Cartesian pose moves along x/y by the
        s/d widths, and its yaw by the heading width.
        """
        r = self.randomize
        if r is None:
            return self
        chosen = set(r.ids) if r.ids is not None else {o.id for o in self.obstacles}
        out = []
        for o in self.obstacles:
            if o.id not in chosen:
                out.append(o)
                continue
            ds, dd, dh = (rng.uniform(-0.5, 0.5, 3) * (r.s, r.d, r.heading)).tolist()
            if o.frenet is not None:
                f = o.frenet
                moved = f.model_copy(update={"s": f.s + ds, "d": f.d + dd, "heading": f.heading + dh})
                out.append(o.model_copy(update={"frenet": moved}))
            else:
                p = o.pose
                assert p is not None  # an obstacle is placed by its Frenet pose or its map pose
                moved_pose = p.model_copy(update={"x": p.x + ds, "y": p.y + dd, "yaw": p.yaw + dh})
                out.append(o.model_copy(update={"pose": moved_pose}))
        return self.model_copy(update={"obstacles": out})


def _first_error(err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "tagged-union")))
    msg = e["msg"].removeprefix("Value error, ")
    # a scenario-wide check has no location: its message names the fields itself
    return (f"{loc}: {msg}" if loc else msg).replace("\n", " ")


def parse_scenario(data: object, source: str = "<scenario>") -> Scenario:
    """Validate a decoded scenario document; raises ScenarioError naming source and field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: {_first_error(err)}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises ScenarioError with a one-line reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"{p}: cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {err.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ScenarioError(f"{p}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
    except RecursionError:
        raise ScenarioError(f"{p}: invalid JSON: nested too deeply") from None
    return parse_scenario(data, str(p))
