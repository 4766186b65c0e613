"""Messages between the services (DESIGN §3) and their conversions to and from `common.model`.

Every message is a frozen, strict pydantic model with a `Header`; floats are finite (no
stage may publish NaN or inf) and array lengths are checked. Arrays are read-only numpy
arrays (see `common.codec`), handed to the model values without copying. For each value
type the round trip value → message → bytes → message → value is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal, Protocol, Self, TypeVar

import numpy as np
from pydantic import BaseModel, Field, model_validator

from common import topics
from common.codec import FloatArray, IndexArray, PointArray, TrajectoryArray, WireModel
from common.fields import Acceleration, Metres, MetresPerSecond, Radians
from common.frenet import ReferencePath as FrenetPath
from common.model import (
    Corridor,
    EgoFrenet,
    EgoState,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObjectKind,
    ObstacleKind,
    Partition,
    Path,
    PathResult,
    PathStatus,
    PerceivedObject,
    RoadLimits,
)
from common.scenario import Scenario, Vehicle

Count = Annotated[int, Field(ge=0)]
NonNegative = Annotated[float, Field(ge=0)]
SteeringAngle = Annotated[float, Field(description="steering angle δ [rad]")]  # the ego state's, a command's


class Header(WireModel):
    stamp_ns: int = Field(ge=0, description="publish time, time.time_ns() [ns]")
    seq: int = Field(ge=0, description="per-key publish counter of the publisher")
    source: str = Field(description="publishing service")
    cycle: int = Field(ge=0, description="id of the perception frame that started this cycle")
    run: str = Field("", description="run id of the publishing process (ZenohSettings.run_id); '' outside a run "
                     "and in logs recorded before run ids")
    frame_ns: int = Field(0, ge=0, description="publish time of the perception frame (ObjectList) that started this "
                          "cycle, time.time_ns() [ns]; 0: not known (the frame itself, a message outside a cycle, "
                          "logs recorded before it)")
    sim_time: float | None = Field(None, ge=0, allow_inf_nan=False,
                                   description="simulated time [s] under the sim clock (lockstep), stamped by the "
                                   "vehicle bridge: of the state for a VehicleState or Command, of the perception "
                                   "frame for every message of a cycle; None under the wall clock")

    @classmethod
    def for_cycle(cls, cycle: int, frame_ns: int = 0, sim_time: float | None = None) -> Header:
        """A header carrying only the cycle id and its frame's times; the publisher stamps the rest on put."""
        return cls(stamp_ns=0, seq=0, source="", cycle=int(cycle), frame_ns=int(frame_ns), sim_time=sim_time)

    @classmethod
    def after(cls, upstream: Header) -> Header:
        """The header of a message a stage computes from `upstream`'s: its cycle and its frame's times."""
        return cls.for_cycle(upstream.cycle, upstream.frame_ns, upstream.sim_time)

    @property
    def lockstep(self) -> bool:
        """Sent under the sim clock: every time a stage decides by is `sim_time`, not a wall clock."""
        return self.sim_time is not None

    def time(self) -> float:
        """The time [s] a stage decides by: the simulated time under the sim clock, else the publish time
        (time.time_ns(), the bridge's clock for the perception frame: the hosts' clocks must agree)."""
        return self.sim_time if self.sim_time is not None else self.stamp_ns * 1e-9


# -- route and vehicle -----------------------------------------------------------------
class Stamped(Protocol):
    """What every message published on a key has: a Header (the typing of `message_for_key`'s types)."""

    header: Header


class VehicleParams(WireModel):
    """The wire form of `common.scenario.Vehicle` (the one vehicle type): same fields; `from_vehicle` and
    `to_vehicle` are the conversions."""

    length: float = Field(gt=0, description="body length [m]")
    width: float = Field(gt=0, description="body width [m]")
    lf: float = Field(gt=0, description="centre of mass to front axle ℓf [m]")
    lr: float = Field(gt=0, description="centre of mass to rear axle ℓr [m]")
    max_steer: float = Field(gt=0, description="steering angle limit |δ| [rad]")
    max_speed: float = Field(gt=0, description="[m/s]")
    max_accel: float = Field(gt=0, description="[m/s²]")
    max_decel: float = Field(gt=0, description="[m/s²], positive")
    physical_decel: float | None = Field(None, gt=0, description="the physical braking limit of an emergency stop "
                                         "[m/s²]; null: max_decel")

    @classmethod
    def from_vehicle(cls, v: Vehicle) -> Self:
        return cls.model_validate({k: None if getattr(v, k) is None else float(getattr(v, k)) for k in cls.model_fields})

    def to_vehicle(self) -> Vehicle:
        return Vehicle.model_validate(self.model_dump())


class ReferencePathMsg(WireModel):
    header: Header
    scenario: str = Field(description="scenario name")
    waypoints: PointArray = Field(description="global route, (m ≥ 2, 2) map-frame [x, y] [m]")
    right_limit: float = Field(description="lowest drivable d [m]")
    left_limit: float = Field(description="highest drivable d [m]")
    lane_width: float = Field(gt=0, description="[m]")
    goal_s: float = Field(description="goal along the path [m]")
    cruise_speed: float = Field(gt=0, description="desired speed [m/s]")
    profile: PointArray | None = Field(None, description="road limits varying along s: (m, 2) rows of [right, "
                                                         "left] d [m] at the stations profile_s; none: constant")
    profile_s: FloatArray | None = Field(None, description="stations of the profile rows, increasing [m]")
    frame_period: float | None = Field(None, gt=0, allow_inf_nan=False,
                                       description="time between two perception frames [s]: the tracker's stale "
                                       "limit under the sim clock counts from the next frame's due time; None: "
                                       "not known (logs recorded before it)")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if len(self.waypoints) < 2:
            raise ValueError("waypoints needs at least 2 points")
        if self.right_limit >= self.left_limit:
            raise ValueError("right_limit must be below left_limit")
        _check_profile(self.profile, self.profile_s)
        return self

    @classmethod
    def from_scenario(cls, scenario: Scenario, header: Header) -> Self:
        return cls(
            header=header,
            scenario=scenario.name,
            waypoints=np.asarray(scenario.reference_path.waypoints, dtype=float),
            right_limit=float(scenario.road.right_limit),
            left_limit=float(scenario.road.left_limit),
            lane_width=float(scenario.road.lane_width),
            goal_s=float(scenario.goal.s),
            cruise_speed=float(scenario.ego.cruise_speed),
            **_profile_fields(scenario.road.limits()),
            frame_period=1.0 / scenario.perception.rate_hz,
        )

    def road(self) -> RoadLimits:
        return _road(self.right_limit, self.left_limit, self.profile, self.profile_s)

    def to_reference_path(self) -> FrenetPath:
        """The Frenet frame of the route (builds the spline: cache it, don't call per cycle)."""
        return FrenetPath(self.waypoints)


class EgoStateFields(WireModel):
    """`common.model.EgoState`'s fields (map frame, centre of mass): the ego state as EgoStateMsg and VehicleStateMsg
    carry it."""

    x: Metres
    y: Metres
    yaw: Radians
    speed: MetresPerSecond
    steer: SteeringAngle
    accel: Acceleration
    stamp: float = Field(description="state time on the bridge's clock (simulated in sim) [s]")

    def to_ego(self) -> EgoState:
        return EgoState(**{k: getattr(self, k) for k in EgoStateFields.model_fields})


class EgoStateMsg(EgoStateFields):
    """`common.model.EgoState`: map frame, centre of mass."""

    @classmethod
    def from_ego(cls, ego: EgoState) -> Self:
        return cls(**{k: float(getattr(ego, k)) for k in cls.model_fields})


class _WithHeader(WireModel):
    """A message published on a key: its Header the first field."""

    header: Header


# the header first on the wire, then the ego state's fields: pydantic lays out the bases' fields from the last base on
# (no docstring: a model's docstring is its JSON schema's description, which every log records)
class VehicleStateMsg(EgoStateFields, _WithHeader):
    vehicle: VehicleParams
    step: Count | None = Field(None, description="control step of the sim clock this state opens: the tracker "
                               "answers it with one Command (CommandMsg.step); None under the wall clock, and for "
                               "the states a lockstep bridge sends before its first step")
    frame: Count | None = Field(None, description="the perception frame taken at this step, whose path the step's "
                                "command follows (sim clock); None: no frame at this step")
    pace: float | None = Field(None, ge=0, allow_inf_nan=False,
                               description="the speed the mission asks for now [m/s] (a timed goal's pace); None: "
                               "the route's cruise speed")

    @classmethod
    def from_ego(cls, ego: EgoState, vehicle: Vehicle | VehicleParams, header: Header, *, step: int | None = None,
                 frame: int | None = None, pace: float | None = None) -> Self:
        params = vehicle if isinstance(vehicle, VehicleParams) else VehicleParams.from_vehicle(vehicle)
        return cls(header=header, vehicle=params, step=step, frame=frame, pace=pace,
                   **EgoStateMsg.from_ego(ego).model_dump())


# -- perception ------------------------------------------------------------------------
class PerceivedObjectMsg(WireModel):
    id: str = Field(min_length=1)
    kind: Literal["vehicle", "pedestrian"]
    x: float = Field(description="centre [m]")
    y: float = Field(description="centre [m]")
    yaw: Radians
    speed: MetresPerSecond
    length: float = Field(gt=0, description="[m]")
    width: float = Field(gt=0, description="[m]")
    future: TrajectoryArray | None = Field(None, description="its recorded future (`--prediction recorded`): rows "
                                           "[τ [s] after the frame, x, y [m] of the centre], τ increasing from 0; "
                                           "None: none, predicted at constant velocity")

    @model_validator(mode="after")
    def _check(self) -> Self:
        f = self.future
        if f is not None and (len(f) == 0 or f[0, 0] != 0.0 or (len(f) > 1 and not (f[1:, 0] > f[:-1, 0]).all())):
            raise ValueError("future: its times must start at 0 and increase")
        return self

    @classmethod
    def from_object(cls, o: PerceivedObject) -> Self:
        return cls(
            id=o.id, kind=ObjectKind(o.kind).value, x=float(o.x), y=float(o.y), yaw=float(o.yaw),
            speed=float(o.speed), length=float(o.length), width=float(o.width), future=o.future,
        )

    def to_object(self) -> PerceivedObject:
        return PerceivedObject(
            id=self.id, kind=ObjectKind(self.kind), x=self.x, y=self.y, yaw=self.yaw,
            speed=self.speed, length=self.length, width=self.width, future=self.future,
        )


def _unique(ids: list[str], what: str) -> None:
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"duplicate {what} ids {dup}")


class ObjectListMsg(WireModel):
    header: Header
    ego: EgoStateMsg = Field(description="ego state at capture time")
    objects: list[PerceivedObjectMsg]

    @model_validator(mode="after")
    def _check(self) -> Self:
        _unique([o.id for o in self.objects], "object")
        return self

    @classmethod
    def from_perception(cls, objects: Sequence[PerceivedObject], ego: EgoState, header: Header) -> Self:
        objs = [PerceivedObjectMsg.from_object(o) for o in objects]
        return cls(header=header, ego=EgoStateMsg.from_ego(ego), objects=objs)

    def to_objects(self) -> list[PerceivedObject]:
        return [o.to_object() for o in self.objects]

    def to_ego(self) -> EgoState:
        return self.ego.to_ego()


# -- Data Processor --------------------------------------------------------------------
class FrenetObstacleMsg(WireModel):
    """`common.model.FrenetObstacle`; its NaN-padded predicted_d travels as (knots, values)."""

    id: str = Field(min_length=1)
    kind: Literal["vehicle", "pedestrian", "pedestrian_cluster"]
    members: list[str] = Field(description="ids of the perceived objects it covers")
    s: Metres
    d: Metres
    heading: float = Field(description="relative to the path tangent [rad]")
    speed: MetresPerSecond
    vs: float = Field(description="ṡ [m/s]")
    vd: float = Field(description="ḋ [m/s]")
    outline: PointArray = Field(description="safety-augmented outline, [s, d] vertices [m]")
    points: PointArray = Field(description="edge points 𝒪_t, [s, d] [m], at least one")
    footprint: PointArray = Field(description="true outline, [s, d] vertices [m]")
    dynamic: bool
    predicted_knots: IndexArray | None = Field(description="knots k where d̂_k is predicted, increasing")
    predicted_d: FloatArray | None = Field(description="d̂_k at those knots [m]")
    prediction: TrajectoryArray | None = Field(description="constant-velocity trajectory, rows [t [s], s, d [m]]")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if len(self.points) == 0:
            raise ValueError("points is empty")
        k, v = self.predicted_knots, self.predicted_d
        if (k is None) != (v is None):
            raise ValueError("predicted_knots and predicted_d go together")
        if k is not None and v is not None:
            if len(k) != len(v):
                raise ValueError(f"predicted_knots has {len(k)} entries, predicted_d {len(v)}")
            if len(k) > 1 and not (k[1:] > k[:-1]).all():
                raise ValueError("predicted_knots must be strictly increasing")
        return self

    @classmethod
    def from_obstacle(cls, o: FrenetObstacle, n: int) -> Self:
        """`n`: the grid's knot count, the length of `o.predicted_d`."""
        knots = values = None
        if o.predicted_d is not None:
            pd = np.asarray(o.predicted_d, dtype=float)
            if pd.shape != (n,):
                raise ValueError(f"obstacle {o.id}: predicted_d has shape {pd.shape}, grid has {n} knots")
            knots = np.flatnonzero(~np.isnan(pd))
            values = pd[knots]
        return cls(
            id=o.id, kind=ObstacleKind(o.kind).value, members=list(o.members),
            s=float(o.s), d=float(o.d), heading=float(o.heading), speed=float(o.speed),
            vs=float(o.vs), vd=float(o.vd), outline=o.outline, points=o.points, footprint=o.footprint,
            dynamic=bool(o.dynamic), predicted_knots=knots, predicted_d=values, prediction=o.prediction,
        )

    def to_obstacle(self, n: int) -> FrenetObstacle:
        predicted = None
        if self.predicted_d is not None:
            predicted = np.full(n, np.nan)
            predicted[self.predicted_knots] = self.predicted_d
            predicted.flags.writeable = False
        return FrenetObstacle(
            id=self.id, kind=ObstacleKind(self.kind), members=tuple(self.members),
            s=self.s, d=self.d, heading=self.heading, speed=self.speed, vs=self.vs, vd=self.vd,
            outline=self.outline, points=self.points, footprint=self.footprint, dynamic=self.dynamic,
            predicted_d=predicted, prediction=self.prediction,
        )


class FrenetEgoMsg(WireModel):
    """Ego in the Frenet frame (`EgoFrenet`) plus its map pose at the same instant."""

    s: Metres
    d: Metres
    phi: float = Field(description="heading relative to the path tangent φ [rad]")
    speed: MetresPerSecond
    x: float = Field(description="map [m]")
    y: float = Field(description="map [m]")
    yaw: float = Field(description="map [rad]")


class GridMsg(WireModel):
    s0: float = Field(description="first knot s_0 [m]")
    ds: float = Field(gt=0, description="knot spacing Δs [m]")
    n: int = Field(ge=1, le=1_000_000, description="number of knots N")


class RoadMsg(WireModel):
    right: float = Field(description="lowest drivable d [m]")
    left: float = Field(description="highest drivable d [m]")
    profile: PointArray | None = Field(None, description="limits varying along s: (m, 2) rows of [right, left] "
                                                         "d [m] at the stations profile_s; none: constant")
    profile_s: FloatArray | None = Field(None, description="stations of the profile rows, increasing [m]")

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.right >= self.left:
            raise ValueError("road right must be below left")
        _check_profile(self.profile, self.profile_s)
        return self

    @classmethod
    def from_road(cls, road: RoadLimits) -> Self:
        return cls(right=float(road.right), left=float(road.left), **_profile_fields(road))

    def to_road(self) -> RoadLimits:
        return _road(self.right, self.left, self.profile, self.profile_s)


def _profile_fields(road: RoadLimits) -> dict[str, np.ndarray]:
    if not road.profile:
        return {}
    p = np.asarray(road.profile, dtype=float)
    return {"profile": np.ascontiguousarray(p[:, 1:]), "profile_s": np.ascontiguousarray(p[:, 0])}


def _check_profile(profile: np.ndarray | None, s: np.ndarray | None) -> None:
    if (profile is None) != (s is None):
        raise ValueError("profile and profile_s come together")
    if profile is None or s is None:
        return
    if len(profile) != len(s) or len(s) == 0:
        raise ValueError(f"profile has {len(profile)} rows for {len(s)} stations (at least one)")
    if np.any(np.diff(s) <= 0):
        raise ValueError("profile_s must increase strictly")
    if np.any(profile[:, 0] >= profile[:, 1]):
        raise ValueError("profile: right must be below left in every row")


def _road(right: float, left: float, profile: np.ndarray | None, s: np.ndarray | None) -> RoadLimits:
    if profile is None or s is None:
        return RoadLimits(right=right, left=left)
    return RoadLimits(right=right, left=left, profile=tuple(
        (float(a), float(b), float(c)) for a, (b, c) in zip(s, profile, strict=True)))


class FrenetObstaclesMsg(WireModel):
    header: Header
    ego: FrenetEgoMsg
    grid: GridMsg
    road: RoadMsg
    static: list[FrenetObstacleMsg]
    dynamic: list[FrenetObstacleMsg]

    @model_validator(mode="after")
    def _check(self) -> Self:
        if any(o.dynamic for o in self.static) or not all(o.dynamic for o in self.dynamic):
            raise ValueError("static obstacles must have dynamic=false, dynamic ones dynamic=true")
        _unique([o.id for o in self.static + self.dynamic], "obstacle")
        n = self.grid.n
        for o in self.static + self.dynamic:
            if o.predicted_knots is not None and len(o.predicted_knots) and int(o.predicted_knots[-1]) >= n:
                raise ValueError(f"obstacle {o.id}: predicted knot {int(o.predicted_knots[-1])} beyond grid n={n}")
        return self

    @classmethod
    def from_scene(cls, scene: FrenetScene, header: Header, ego_map: EgoState) -> Self:
        """`ego_map`: the ego's map pose (x, y, yaw) the scene was computed from."""
        e, g, n = scene.ego, scene.grid, scene.grid.n
        return cls(
            header=header,
            ego=FrenetEgoMsg(
                s=float(e.s), d=float(e.d), phi=float(e.phi), speed=float(e.speed),
                x=float(ego_map.x), y=float(ego_map.y), yaw=float(ego_map.yaw),
            ),
            grid=GridMsg(s0=float(g.s0), ds=float(g.ds), n=int(n)),
            road=RoadMsg.from_road(scene.road),
            static=[FrenetObstacleMsg.from_obstacle(o, n) for o in scene.static],
            dynamic=[FrenetObstacleMsg.from_obstacle(o, n) for o in scene.dynamic],
        )

    def to_scene(self) -> FrenetScene:
        n = self.grid.n
        return FrenetScene(
            ego=EgoFrenet(s=self.ego.s, d=self.ego.d, phi=self.ego.phi, speed=self.ego.speed),
            static=tuple(o.to_obstacle(n) for o in self.static),
            dynamic=tuple(o.to_obstacle(n) for o in self.dynamic),
            grid=Grid(s0=self.grid.s0, ds=self.grid.ds, n=n),
            road=self.road.to_road(),
        )

    def ego_map(self) -> EgoState:
        """The ego's map pose and speed the scene was computed from."""
        return EgoState(x=self.ego.x, y=self.ego.y, yaw=self.ego.yaw, speed=self.ego.speed)


# -- Decision Governor, Boundary Generator, Path Optimizer -----------------------------
class PartitionMsg(WireModel):
    header: Header
    lower: list[str] = Field(description="𝒪^lb: ids bounding the corridor from below")
    upper: list[str] = Field(description="𝒪^ub: ids bounding the corridor from above")
    risk: list[str] = Field(description="ids left to the optimizer as risk terms")
    blocked: list[str] = Field(description="ids neither gap of which fits the ego")
    policy: str = Field(description="decision policy that produced it")
    governor: str = Field(description="instance id of the deciding governor")
    epoch: Count = Field(description="governor epoch; increases at every hand-over")

    @model_validator(mode="after")
    def _check(self) -> Self:
        _unique(self.lower + self.upper + self.risk + self.blocked, "partitioned obstacle")
        return self

    @classmethod
    def from_partition(cls, p: Partition, header: Header, governor: str, epoch: int) -> Self:
        return cls(
            header=header, lower=list(p.lower), upper=list(p.upper), risk=list(p.risk), blocked=list(p.blocked),
            policy=p.policy, governor=governor, epoch=int(epoch),
        )

    def to_partition(self) -> Partition:
        return Partition(
            lower=tuple(self.lower), upper=tuple(self.upper), risk=tuple(self.risk), blocked=tuple(self.blocked),
            policy=self.policy,
        )


C = TypeVar("C", bound=BaseModel)


class BoundsSettings(WireModel):
    """The Boundary Generator's settings a corridor was built with (`services.bounds.config.BoundsConfig`'s fields):
    the optimizer re-runs Algorithm 1 with them for the risk sides it holds, so it plans in the corridor bounds
    meant, whatever `--config` the bounds service was given."""

    road_margin: float = Field(ge=0, description="clearance from the road edges [m]")
    ego_margin: float = Field(ge=0, description="extra clearance added to the ego half-width [m]")
    longitudinal_dilation: bool = Field(description="obstacle bounds widened along s by the ego half-length")

    @classmethod
    def of(cls, config: BaseModel) -> Self:
        """The settings of a `BoundsConfig` (the wire form its fields travel in)."""
        return cls(**config.model_dump())

    def to(self, config_model: type[C]) -> C:
        """These settings as a `BoundsConfig` (the model is passed in: common/ imports no stage)."""
        return config_model(**self.model_dump())


class CorridorMsg(WireModel):
    header: Header
    s: FloatArray = Field(description="knots s_k [m]")
    d_lb: FloatArray = Field(description="lower bound d_lb[k] [m]")
    d_ub: FloatArray = Field(description="upper bound d_ub[k] [m]")
    blocked: list[bool] = Field(description="no position fits at knot k")
    governor: str = Field(description="governor instance whose partition it follows ('' for a closed corridor)")
    epoch: Count
    partition_cycle: Count | None = Field(
        None, description="cycle of the Partition it was built from when not its own (bounds held the last "
        "partition of a silent governor); None: its own cycle, or none for a closed corridor"
    )
    bounds: BoundsSettings | None = Field(
        None, description="the settings bounds built it with (the optimizer holds a risk side with them); None: "
        "not sent (a log from before the field), the optimizer's own defaults"
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        n = len(self.s)
        if n == 0:
            raise ValueError("corridor has no knots")
        if not (len(self.d_lb) == len(self.d_ub) == len(self.blocked) == n):
            raise ValueError(
                f"lengths differ: s {n}, d_lb {len(self.d_lb)}, d_ub {len(self.d_ub)}, blocked {len(self.blocked)}"
            )
        return self

    @classmethod
    def from_corridor(cls, c: Corridor, header: Header, governor: str, epoch: int,
                      partition_cycle: int | None = None, bounds: BoundsSettings | None = None) -> Self:
        return cls(
            header=header, s=c.s, d_lb=c.d_lb, d_ub=c.d_ub, blocked=np.asarray(c.blocked, dtype=bool).tolist(),
            governor=governor, epoch=int(epoch), partition_cycle=partition_cycle, bounds=bounds,
        )

    def to_corridor(self) -> Corridor:
        blocked = np.array(self.blocked, dtype=bool)
        blocked.flags.writeable = False
        return Corridor(s=self.s, d_lb=self.d_lb, d_ub=self.d_ub, blocked=blocked)


_PATH_ARRAYS = ("s", "d", "phi", "x", "y", "yaw", "kappa")


class LocalPathMsg(WireModel):
    header: Header
    status: Literal["optimal", "slacked", "fallback", "blocked"]
    s: FloatArray = Field(description="knots [m]")
    d: FloatArray = Field(description="lateral offset [m]")
    phi: FloatArray = Field(description="heading relative to the path φ [rad]")
    u: FloatArray = Field(description="input u_k between knots k and k+1 [rad], n−1 entries")
    x: FloatArray = Field(description="map [m]")
    y: FloatArray = Field(description="map [m]")
    yaw: FloatArray = Field(description="map [rad]")
    kappa: FloatArray = Field(description="curvature κ [1/m]")
    cost: float | None = Field(description="objective value; None for a fallback path, which has none")
    iterations: Count
    solve_ms: NonNegative = Field(description="[ms]")
    max_slack: NonNegative = Field(description="largest corridor slack α [m]")
    solver: str
    message: str = Field(description="solver message")
    stop_s: float | None = Field(description="s of the first blocked knot [m], None when open")
    governor: str
    epoch: Count

    @model_validator(mode="after")
    def _check(self) -> Self:
        n = len(self.s)
        if n == 0:
            raise ValueError("path has no knots")
        bad = [f"{f} {len(getattr(self, f))}" for f in _PATH_ARRAYS if len(getattr(self, f)) != n]
        if len(self.u) != n - 1:
            bad.append(f"u {len(self.u)} (want {n - 1})")
        if bad:
            raise ValueError(f"lengths differ from s ({n}): " + ", ".join(bad))
        return self

    @classmethod
    def from_result(
        cls, result: PathResult, header: Header, stop_s: float | None, governor: str, epoch: int
    ) -> Self:
        p = result.path
        return cls(
            header=header, status=PathStatus(result.status).value,
            s=p.s, d=p.d, phi=p.phi, u=p.u, x=p.x, y=p.y, yaw=p.yaw, kappa=p.kappa,
            cost=None if result.status is PathStatus.FALLBACK and not math.isfinite(result.cost) else float(result.cost),
            iterations=int(result.iterations), solve_ms=float(result.solve_ms),
            max_slack=float(result.max_slack), solver=result.solver, message=result.message,
            stop_s=None if stop_s is None else float(stop_s), governor=governor, epoch=int(epoch),
        )

    def to_path(self) -> Path:
        return Path(s=self.s, d=self.d, phi=self.phi, u=self.u, x=self.x, y=self.y, yaw=self.yaw, kappa=self.kappa)

    def to_result(self) -> PathResult:
        return PathResult(
            status=PathStatus(self.status), path=self.to_path(), cost=math.nan if self.cost is None else self.cost, iterations=self.iterations,
            solve_ms=self.solve_ms, max_slack=self.max_slack, solver=self.solver, message=self.message,
            stop_s=self.stop_s,
        )


# -- tracker, diagnostics, admin -------------------------------------------------------
class CommandMsg(WireModel):
    header: Header
    speed: float = Field(description="target speed [m/s]")
    accel: float = Field(description="acceleration [m/s²]")
    steer: SteeringAngle
    stop: bool = Field(description="stop now (blocked corridor, stale inputs, fault)")
    reason: str = Field(description="why, for logs; empty when driving normally")
    path_cycle: Count | None = Field(description="cycle of the local path followed, None before the first")
    step: Count | None = Field(None, description="the control step (VehicleStateMsg.step) this command answers "
                               "under the sim clock; None under the wall clock")


class DiagnosticsMsg(WireModel):
    header: Header
    service: str
    instance: str
    pid: Count
    state: str = Field(description="e.g. starting, running, waiting, closing")
    published: Count = Field(description="messages published (diagnostics excluded)")
    received: Count = Field(description="messages decoded and handed to the service")
    rejected: Count = Field(description="payloads that failed validation")
    dropped: Count = Field(description="messages never handed over: superseded by a newer one, or queue overflow")
    errors: Count = Field(description="exceptions raised by the service's handlers")
    rejected_by_key: dict[str, Count]
    dropped_by_key: dict[str, Count]
    rates_hz: dict[str, NonNegative] = Field(description="arrival rate per subscribed key [Hz]")
    latency_ms: dict[str, float] = Field(description="free-form latency statistics set by the service [ms]")
    notes: list[str]
    ready: bool = Field(False, description="every input the service needs before a first cycle is in (route, "
                        "vehicle params, an active governor's role): a lockstep bridge starts once all are")


class AdminEventMsg(WireModel):
    """A policy switch, hand-over or other administrative change, published on topics.events."""

    header: Header
    service: str
    instance: str
    event: str
    detail: dict[str, str]


Message = (
    ReferencePathMsg | VehicleStateMsg | ObjectListMsg | FrenetObstaclesMsg | PartitionMsg | CorridorMsg
    | LocalPathMsg | CommandMsg | DiagnosticsMsg | AdminEventMsg
)

CHANNEL_MESSAGES: dict[topics.Channel, type[WireModel]] = {
    topics.Channel.REFERENCE: ReferencePathMsg,
    topics.Channel.VEHICLE_STATE: VehicleStateMsg,
    topics.Channel.OBJECTS: ObjectListMsg,
    topics.Channel.FRENET_OBSTACLES: FrenetObstaclesMsg,
    topics.Channel.PARTITION: PartitionMsg,
    topics.Channel.CORRIDOR: CorridorMsg,
    topics.Channel.LOCAL_PATH: LocalPathMsg,
    topics.Channel.COMMAND: CommandMsg,
}


def message_for_key(key: str) -> type[WireModel] | None:
    """The message type published on `key` (data channels, diag, events); None if unknown."""
    ch = topics.parse_channel(key)
    if ch is not None:
        return CHANNEL_MESSAGES[ch.channel]
    dk = topics.parse_diag(key)
    if dk is not None:
        return AdminEventMsg if dk.events else DiagnosticsMsg
    return None
