"""Configuration of the vehicle bridge's `mushr` backend (the `sim` backend's is `simulation.config.SimConfig`)."""

from __future__ import annotations

from typing import Self

from pydantic import ConfigDict, Field

from common.fields import VehicleScaled, non_negative, positive


class MushrConfig(VehicleScaled):
    """The `mushr` backend: command stream, staleness limits and the other cars' speed estimate.

    Speeds and lengths are for a full-size car; `scaled(k)` gives the MuSHR's (k ≈ 0.1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    command_rate_hz: float = Field(
        50.0, ge=20.0, description="AckermannDriveStamped rate; MuSHR's mux drops an input after 0.2 s [Hz]"
    )
    command_timeout: float = positive(0.3, "a tracker Command older than this is stale → zero speed", "s")
    pose_timeout: float = positive(
        0.25, "no ego pose for longer than this → zero speed (one command period later at most, so within 0.3 s of "
        "the last pose)", "s")
    odom_timeout: float = positive(0.3, "older odometry is ignored and the speed is taken from the poses", "s")
    speed_lead: float = positive(0.3, "the speed sent stays within max acceleration × this of the measured speed", "s")
    accel_time_constant: float = positive(0.2, "low-pass time constant of the ego acceleration estimate", "s")
    speed_window: float = positive(0.5, "another car's velocity: straight-line fit of its poses over this window", "s")
    static_speed: float = non_negative(1.0, "another car slower than this is reported static, speed 0", "m/s")
    lost_car_after: float = positive(
        1.0, "another car without a pose for this long is reported static where last seen", "s")

    def scaled(self, k: float) -> Self:
        """A copy for a car k times the full-size one: the speed threshold scales, times do not."""
        return self.model_copy(update={"static_speed": self.static_speed * k})
