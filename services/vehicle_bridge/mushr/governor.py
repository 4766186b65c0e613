"""The tracker's Commands as drives for MuSHR's speed-controlled VESC (zero speed on a stale command or pose). Pure."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.profiles import VehicleProfile


@dataclass(frozen=True)
class Setpoint:
    """What the tracker asked: target speed [m/s], acceleration [m/s²], steering angle [rad], stop."""

    speed: float
    accel: float
    steer: float
    stop: bool


class DriveReason(StrEnum):
    """Why a drive has the speed it has (`Drive.reason`)."""

    DRIVE = "drive"  # following the tracker
    STOP = "stop"  # the tracker commands a stop
    NO_COMMAND = "no command"
    STALE_COMMAND = "stale command"  # the tracker went quiet (it also stops on a stale path)
    LOST_POSE = "lost pose"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class Drive:
    """One AckermannDrive: speed [m/s], steering angle [rad], |acceleration| [m/s²], and why."""

    speed: float
    steering_angle: float
    acceleration: float
    reason: DriveReason


class DriveGovernor:
    """The tracker's Commands as drives for MuSHR's speed-controlled VESC.

    The tracker asks for an acceleration (its speed target is the profile at the car's own
    position, which is the current speed when starting from rest), so the speed sent is that
    acceleration integrated: v_sp ← v_sp + a·Δt, kept within a·`speed_lead` of the measured
    speed so it cannot run away from the car, and within [0, max_speed]. Zero speed (steering
    held) without a fresh command or pose; the setpoint restarts from the car's speed after it.
    """

    def __init__(self, profile: VehicleProfile, config: MushrConfig):
        self.profile, self.config = profile, config
        self.speed = 0.0  # the setpoint v_sp [m/s]
        self.steer = 0.0  # last commanded steering angle [rad]

    def drive(self, setpoint: Setpoint | None, command_age: float, pose_age: float, speed: float,
              dt: float) -> Drive:
        """The drive to send now. `command_age`, `pose_age`: since the newest Command and ego pose [s];
        `speed`: the car's measured speed [m/s]; `dt`: since the previous drive [s]."""
        veh, cfg = self.profile.vehicle, self.config
        reason = DriveReason.DRIVE
        if setpoint is None:
            reason = DriveReason.NO_COMMAND
        elif pose_age > cfg.pose_timeout:
            reason = DriveReason.LOST_POSE
        elif command_age > cfg.command_timeout:
            reason = DriveReason.STALE_COMMAND
        if setpoint is None or reason is not DriveReason.DRIVE:
            return self._zero_speed(reason)
        self.steer = float(np.clip(setpoint.steer, -veh.max_steer, veh.max_steer))
        if setpoint.stop:
            return self._zero_speed(DriveReason.STOP)
        accel = float(np.clip(setpoint.accel, -veh.max_decel, veh.max_accel))
        lead = max(veh.max_accel, veh.max_decel) * cfg.speed_lead
        v = min(max(self.speed + accel * min(max(dt, 0.0), cfg.speed_lead), speed - lead), speed + lead)
        self.speed = float(np.clip(v, 0.0, veh.max_speed))  # the planner never reverses
        return Drive(self.speed, self.steer, abs(accel), DriveReason.DRIVE)

    def shutdown(self) -> Drive:
        return self._zero_speed(DriveReason.SHUTDOWN)

    def _zero_speed(self, reason: DriveReason) -> Drive:
        """A drive at zero speed, the steering held, for `reason`; the setpoint restarts from the car's speed."""
        self.speed = 0.0
        return Drive(0.0, self.steer, 0.0, reason)

