"""Scenario files (`fcp-scenario/1`): the pydantic model of `scenario.schema.json`.

Field names and defaults follow the schema exactly. SI units, radians; Frenet d is
positive to the left of the reference path.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.model import EgoShape

FORMAT = "fcp-scenario/1"
FULL_SIZE_LENGTH = 4.5  # [m] the car every length default is tuned for


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming file and field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ReferencePathSpec(_Model):
    waypoints: list[tuple[float, float]] = Field(
        min_length=2, description="global route as [x, y] map-frame points [m]"
    )


class Road(_Model):
    right_limit: float = Field(description="lowest drivable d [m]")
    left_limit: float = Field(description="highest drivable d [m]")
    lane_width: float = Field(3.5, gt=0, description="width of one lane [m]")

    @model_validator(mode="after")
    def _ordered(self) -> "Road":
        if self.right_limit >= self.left_limit:
            raise ValueError("right_limit must be below left_limit")
        return self


class FrenetPose(_Model):
    s: float = Field(description="along the reference path [m]")
    d: float = Field(description="lateral, left positive [m]")
    heading: float = Field(0.0, description="relative to the path tangent [rad]")


class FrenetState(FrenetPose):
    speed: float = Field(0.0, ge=0, description="[m/s]")


class Vehicle(_Model):
    length: float = Field(4.5, gt=0, description="body length [m]")
    width: float = Field(1.8, gt=0, description="body width [m]")
    lf: float = Field(1.1, gt=0, description="centre of mass to front axle ℓf [m]")
    lr: float = Field(1.7, gt=0, description="centre of mass to rear axle ℓr [m]")
    max_steer: float = Field(0.6, gt=0, description="steering angle limit |δ| [rad]")
    max_speed: float = Field(15.0, gt=0, description="[m/s]")
    max_accel: float = Field(2.0, gt=0, description="[m/s²]")
    max_decel: float = Field(4.0, gt=0, description="[m/s²], positive")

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


class Ego(_Model):
    start: FrenetState
    vehicle: Vehicle = Vehicle()
    cruise_speed: float = Field(8.0, gt=0, description="desired speed along the route [m/s]")


class Pose(_Model):
    x: float = Field(description="[m]")
    y: float = Field(description="[m]")
    yaw: float = Field(0.0, description="[rad]")


class ConstantVelocity(_Model):
    type: Literal["constant_velocity"]
    speed: float = Field(description="along the obstacle's own heading [m/s]")


class FollowLane(_Model):
    type: Literal["follow_lane"]
    speed: float = Field(ge=0, description="along the reference path at constant d [m/s]")


Motion = Annotated[ConstantVelocity | FollowLane, Field(discriminator="type")]

_DEFAULT_SIZE = {"vehicle": (4.5, 1.8), "pedestrian": (0.5, 0.5)}


class Obstacle(_Model):
    id: str = Field(min_length=1)
    kind: Literal["vehicle", "pedestrian"]
    pose: Pose | None = None
    frenet: FrenetPose | None = None
    length: float | None = Field(None, gt=0, description="[m]; vehicles 4.5, pedestrians 0.5")
    width: float | None = Field(None, gt=0, description="[m]; vehicles 1.8, pedestrians 0.5")
    motion: Motion | None = None

    @model_validator(mode="after")
    def _one_position(self) -> "Obstacle":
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
        """Speed of its motion, 0 when static [m/s]."""
        return 0.0 if self.motion is None else abs(self.motion.speed)


class Perception(_Model):
    rate_hz: float = Field(10.0, gt=0, description="planning/perception rate [Hz]")
    range: float = Field(100.0, gt=0, description="perception range [m]")
    position_noise_std: float = Field(0.0, ge=0, description="position noise σ [m]")
    heading_noise_std: float = Field(0.0, ge=0, description="heading noise σ [rad]")


class Randomize(_Model):
    ids: list[str] | None = None
    s: float = Field(0.0, ge=0, description="full width of the uniform s range [m]")
    d: float = Field(0.0, ge=0, description="full width of the uniform d range [m]")
    heading: float = Field(0.0, ge=0, description="full width of the uniform heading range [rad]")


class Goal(_Model):
    s: float = Field(description="the run succeeds when the ego's s passes this [m]")


class Scenario(_Model):
    format: Literal["fcp-scenario/1"]
    name: str = Field(min_length=1)
    description: str = ""
    reference_path: ReferencePathSpec
    road: Road
    ego: Ego
    obstacles: list[Obstacle]
    perception: Perception = Perception()
    randomize: Randomize | None = None
    goal: Goal
    time_limit: float = Field(60.0, gt=0, description="[s] of simulated time")
    seed: int = 0

    @model_validator(mode="after")
    def _unique_ids(self) -> "Scenario":
        ids = [o.id for o in self.obstacles]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"duplicate obstacle ids {dup}")
        return self

    def randomized(self, rng: np.random.Generator) -> "Scenario":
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
                moved = p.model_copy(update={"x": p.x + ds, "y": p.y + dd, "yaw": p.yaw + dh})
                out.append(o.model_copy(update={"pose": moved}))
        return self.model_copy(update={"obstacles": out})


def _first_error(err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "tagged-union")))
    return f"{loc or '<root>'}: {e['msg']}"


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
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ScenarioError(f"{p}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
    return parse_scenario(data, str(p))


def ego_shape(vehicle: Vehicle) -> EgoShape:
    """The planner's view of the ego geometry."""
    return EgoShape(
        length=vehicle.length, width=vehicle.width, lf=vehicle.lf, lr=vehicle.lr, max_steer=vehicle.max_steer
    )
