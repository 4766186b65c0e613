"""Configuration of the simulated car and world: the integration step and the actuator model."""

from __future__ import annotations

from typing import Self

from pydantic import ConfigDict

from common.fields import VehicleScaled, non_negative, positive


class SimConfig(VehicleScaled):
    """Integration and actuator model of the simulated car.

    The vehicle's own limits (steering angle, acceleration, speed, geometry) come from the
    scenario's `ego.vehicle`; these are the parts of the car a scenario does not describe.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    dt: float = positive(0.01, "integration step of the car and the moving obstacles", "s")
    steer_rate_max: float = positive(1.0, "steering-angle rate limit |δ̇|", "rad/s")
    watchdog_timeout: float = positive(
        0.25, "no command for longer than this → brake at max_decel to a stop, steering held; with the tracker's "
        "0.25 s stale limit a stale path ends in a stop within 0.3 s", "s")
    speed_lead: float = positive(0.3, "the speed sent stays within max acceleration × this of the measured speed", "s")
    accel_time_constant: float = non_negative(0.0, "first-order lag of the acceleration actuator τ, 0 = none", "s")

    def scaled(self, k: float) -> Self:
        """A copy for a car k times the full-size one; no field is a length, so it is unchanged."""
        return self.model_copy()
