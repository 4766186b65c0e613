"""The one vehicle type: the scenario's `ego.vehicle`, the planner's ego geometry and limits, the kinematic bicycle."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, model_validator

from common.scenario.ranges import MAX_SPEED, ScenarioModel

FULL_SIZE_LENGTH = 4.5  # [m] the car every length default is tuned for


class Vehicle(ScenarioModel):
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
    physical_decel: float | None = Field(
        None, ge=0.01, le=20.0, description="the car's physical braking limit [m/s²] (tyres and brakes: CommonRoad's "
        "a_max), beyond max_decel: used only by an emergency stop that max_decel cannot make short of a collision; "
        "null: max_decel")

    @model_validator(mode="after")
    def _axles_inside(self) -> Vehicle:
        if self.lf + self.lr >= self.length:
            raise ValueError(f"the wheelbase lf + lr = {self.lf + self.lr:g} m must be shorter than "
                             f"length {self.length:g} m")
        return self

    @property
    def brake_limit(self) -> float:
        """The physical envelope's braking [m/s²]: physical_decel, never below max_decel (the normal envelope's)."""
        return max(self.max_decel, self.physical_decel or 0.0)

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
