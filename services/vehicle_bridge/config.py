"""Configuration of the simulated car and world behind the vehicle bridge's `sim` backend."""

from __future__ import annotations

from typing import Self

from pydantic import BaseModel, ConfigDict, Field


class SimConfig(BaseModel):
    """Integration and actuator model of the simulated car.

    The vehicle's own limits (steering angle, acceleration, speed, geometry) come from the
    scenario's `ego.vehicle`; these are the parts of the car a scenario does not describe.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    dt: float = Field(0.01, gt=0, description="integration step of the car and the moving obstacles [s]")
    steer_rate_max: float = Field(1.0, gt=0, description="steering-angle rate limit |δ̇| [rad/s]")
    watchdog_timeout: float = Field(
        0.3, gt=0, description="no command for longer than this → brake at max_decel to a stop, steering held [s]"
    )
    accel_time_constant: float = Field(
        0.0, ge=0, description="first-order lag of the acceleration actuator τ, 0 = none [s]"
    )

    def scaled(self, k: float) -> Self:
        """A copy for a car k times the full-size one; no field is a length, so it is unchanged."""
        return self.model_copy()
