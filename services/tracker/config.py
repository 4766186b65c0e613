"""Configuration of the tracker: speed planning and control downstream of the path planner."""

from __future__ import annotations

from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field

from common.fields import non_negative, positive
from common.scenario import Vehicle

FULL_SIZE_DECEL = 4.0
"""The braking [m/s²] of the full-size car the defaults are tuned for (`Vehicle()`'s max_decel)."""
FULL_SIZE_SPEED = 15.0
"""Its top speed [m/s] (`Vehicle()`'s max_speed)."""


class TrackerConfig(BaseModel):
    """Speed-profile limits, dynamic-obstacle conflict rules and controller gains.

    The defaults are for a full-size car (4.5 m, 4 m/s² of braking, 15 m/s); `for_vehicle` derives a car's own
    from its length, max_decel and max_speed: lengths with its length, the emergency speed margin with its top speed
    (a slower car's), the jerk bounds with max_decel²/max_speed (the ramp into full braking a fixed share of the stop from top speed).
    Accelerations are comfort limits and stay as they are.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    # -- speed profile --------------------------------------------------------------
    lat_accel_max: float = positive(2.0, "lateral acceleration bound v²|κ| ≤ this", "m/s²")
    stop_margin: float = non_negative(2.0, "stop this far before a blocked knot or conflict", "m")
    comfort_decel: float = positive(
        2.0, "deceleration for curves and slowing; a stop uses up to max_decel if it must", "m/s²")
    static_margin: float = non_negative(
        0.2, "the static-obstacle check grows the ego footprint by this on every side; less than the perception's "
        "buffers, so that a path that keeps its corridor never trips it", "m")
    fallback_speed_factor: float = Field(
        0.5, gt=0, le=1, description="on a FALLBACK path, cap the speed at this fraction of cruise [-]"
    )
    # -- dynamic obstacles (speed-time conflicts) ---------------------------------------
    time_gap: float = non_negative(
        1.5, "margin per closing speed, time_gap·closing speed: along s, and across for a crosser closing in sideways", "s")
    lateral_clearance: float = non_negative(
        0.5, "conflict when |d_path − d_obs| < (ego width + obstacle width)/2 + this", "m")
    speed_profile_dt: float = positive(0.1, "time step of the conflict check and the cost", "s")
    horizon: float = positive(
        10.0, "time horizon of the conflict check and the candidate cost; also the span of a constant-velocity "
        "prediction made for a dynamic obstacle that arrives without one", "s")
    rest_horizon: float = positive(
        20.0, "a stop must be safe this long, and a candidate is checked up to this time with the ego braking at "
        "comfort_decel after the horizon; predictions are extended at their last velocity", "s")
    rest_lateral_margin: float = non_negative(
        0.25, "a place the minimal-risk stop rests the car is clear of a mover's band by this more than "
        "lateral_clearance: the noise in a prediction's d must not put the car at rest inside the band", "m")
    yield_lateral_hysteresis: float = non_negative(
        0.0, "while yielding to an obstacle, its lateral conflict band is wider by this", "m")
    yield_speed_fractions: tuple[Annotated[float, Field(gt=0, lt=1)], ...] = Field(
        (0.75, 0.5, 0.25), description="slow-down candidates, as fractions of the cruise speed [-]"
    )
    follow_headway: float = non_negative(
        1.5, "a car going the ego's way ahead is followed at its speed only from this time gap behind it on "
        "(bumpers apart by follow_headway·its speed); closer, the ego falls back at a slow-down fraction", "s")
    comfort_weight: float = non_negative(0.1, "candidate cost = lost time + comfort_weight·∫a² dt", "s⁴/m²")
    # -- control ----------------------------------------------------------------------
    lookahead_min: float = positive(3.0, "pure-pursuit lookahead ℓd = max(this, gain·v)", "m")
    lookahead_gain: float = non_negative(0.6, "pure-pursuit lookahead per speed", "s")
    speed_kp: float = non_negative(1.0, "speed PID proportional gain", "1/s")
    speed_ki: float = non_negative(0.1, "speed PID integral gain", "1/s²")
    jerk_max: float = positive(1.5, "bound on the rise of the commanded acceleration", "m/s³")
    jerk_min: float = positive(2.5, "bound on the fall of the commanded acceleration, outside emergencies", "m/s³")
    emergency_jerk: float = positive(50.0, "bound on the fall of the commanded acceleration in an emergency", "m/s³")
    brake_release_jerk: float = positive(
        10.0, "bound on the rise of a braking command beyond comfort_decel that the profile no longer needs, "
        "up to comfort_decel (at jerk_max, a release from max_decel would take seconds)", "m/s³")
    emergency_speed_margin: float = positive(
        1.0, "an emergency: the ego faster than the profile at its place by more than this", "m/s")
    speed_preview: float = non_negative(
        0.5, "the controller reads the profile this far ahead of the ego, times its speed", "s")
    integral_limit: float = non_negative(
        1.0, "bound on the integral term's contribution to the acceleration (anti-windup)", "m/s²")

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle) -> Self:
        """Defaults derived from the vehicle (mass-free: its length, max_decel and max_speed): lengths scaled with
        its size, like the planner's (`Vehicle.scale`), the emergency speed margin with its top speed (if below
        the full-size car's), the jerk bounds with max_decel²/max_speed. A ratio to the full-size car within ±20 % counts as 1, as the size
        does, so every full-size car keeps the tuned defaults. The 1/10-scale MuSHR car (2.5 m/s², 1.5 m/s)
        brakes with 3.9 times the jerks: at the full-size ones its whole stop from 0.8 m/s (0.13 m) was shorter
        than the ramp into it, and stops seen within its braking distance were overrun."""
        speed = _ratio(min(vehicle.max_speed / FULL_SIZE_SPEED, 1.0))  # a faster car tracks its profile no worse
        jerk = _ratio((vehicle.max_decel**2 / vehicle.max_speed) / (FULL_SIZE_DECEL**2 / FULL_SIZE_SPEED))
        base = cls().scaled(vehicle.scale) if vehicle.scale != 1.0 else cls()
        return base.model_copy(update={
            "emergency_speed_margin": base.emergency_speed_margin * speed,
            "jerk_max": base.jerk_max * jerk,
            "jerk_min": base.jerk_min * jerk,
            "emergency_jerk": base.emergency_jerk * jerk,
            "brake_release_jerk": base.brake_release_jerk * jerk,
        })

    def scaled(self, k: float) -> Self:
        """A copy with every length multiplied by k (k = 0.1 for the 1/10-scale MuSHR car)."""
        return self.model_copy(
            update={
                "stop_margin": self.stop_margin * k,
                "static_margin": self.static_margin * k,
                "lateral_clearance": self.lateral_clearance * k,
                "yield_lateral_hysteresis": self.yield_lateral_hysteresis * k,
                "rest_lateral_margin": self.rest_lateral_margin * k,
                "lookahead_min": self.lookahead_min * k,
            }
        )


def _ratio(k: float) -> float:
    """k, or 1 within ±20 % of 1 (the tolerance `Vehicle.scale` has)."""
    return 1.0 if abs(k - 1.0) < 0.2 else k
