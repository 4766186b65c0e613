"""The scenario document: its version, the ego, perception and Monte Carlo blocks, where a converted scenario came
from, and the checks across blocks (the start and the goal on the route, version-2 fields in a version-1 file)."""

from __future__ import annotations

from collections import Counter
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from common.scenario.goal import Goal
from common.scenario.obstacles import Obstacle, Trajectory
from common.scenario.poses import FrenetState
from common.scenario.ranges import MAX_OBSTACLES, MAX_ROUTE, MAX_SPEED, ONE_LINE, TURN, ScenarioModel
from common.scenario.road import ReferencePathSpec, Road
from common.scenario.vehicle import Vehicle

FORMAT = "fcp-scenario/2"
FORMATS = ("fcp-scenario/1", FORMAT)  # every version that loads


class Ego(ScenarioModel):
    start: FrenetState
    vehicle: Vehicle = Vehicle()
    cruise_speed: float = Field(8.0, gt=0, le=MAX_SPEED,
                                description=f"desired speed along the route [m/s], > 0 to {MAX_SPEED:g}")


class Perception(ScenarioModel):
    rate_hz: float = Field(10.0, ge=0.1, le=100.0, description="planning/perception rate [Hz], 0.1 to 100")
    range: float = Field(100.0, ge=0.1, le=2000.0, description="perception range [m], 0.1 to 2000")
    position_noise_std: float = Field(0.0, ge=0, le=10.0, description="position noise σ [m], 0 to 10")
    heading_noise_std: float = Field(0.0, ge=0, le=np.pi, description="heading noise σ [rad], 0 to π")


class Randomize(ScenarioModel):
    ids: list[str] | None = Field(None, description="obstacles to move (default: all)")
    s: float = Field(0.0, ge=0, le=MAX_ROUTE, description=f"full width of the uniform s range [m], 0 to {MAX_ROUTE:g}")
    d: float = Field(0.0, ge=0, le=100.0, description="full width of the uniform d range [m], 0 to 100")
    heading: float = Field(0.0, ge=0, le=TURN, description="full width of the uniform heading range [rad], 0 to 2π")


class Source(ScenarioModel):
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


class Scenario(ScenarioModel):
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
