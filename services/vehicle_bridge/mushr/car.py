"""The bridge's view of one MuSHR car: the ego estimate, the other cars, the tracker's newest setpoint and the drives
it turns into, per input and per timer tick. Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.model import EgoState, PerceivedObject
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr.estimation import EgoEstimator, OtherCars, PoseSample
from services.vehicle_bridge.mushr.governor import Drive, DriveGovernor, DriveReason, Setpoint
from services.vehicle_bridge.profiles import VehicleProfile


@dataclass(frozen=True)
class Frame:
    """One perception frame of the other cars: its id, the cars, and the ego at capture."""

    frame: int
    objects: list[PerceivedObject]
    ego: EgoState


class MushrCar:
    """The bridge's view of the car, per input and per timer tick (times injected [s], monotonic): the ego
    estimate, the other cars, the tracker's newest setpoint and the drive governor that turns it into
    drives. Not thread-safe: the node holds one lock around every call."""

    def __init__(self, profile: VehicleProfile, config: MushrConfig, other_cars: list[str], perception_range: float):
        self.estimator = EgoEstimator(profile, config)
        self.others = OtherCars(other_cars, profile, config)
        self.governor = DriveGovernor(profile, config)
        self.perception_range = perception_range  # [m]
        self.setpoint: Setpoint | None = None
        self.command_time = -math.inf  # of the newest Command
        self.last_drive = -math.inf  # of the previous drive
        self.frame = 0  # latest perception frame id
        self.drives = 0  # drives sent (their sequence number)
        self.reason: DriveReason | None = None  # of the previous drive

    def command(self, setpoint: Setpoint, now: float) -> None:
        self.setpoint, self.command_time = setpoint, now

    def pose(self, pose: PoseSample, now: float) -> tuple[EgoState | None, int]:
        """The ego's pose arrived: the ego now, and the frame id its VehicleState carries."""
        self.estimator.on_pose(pose, now)
        return self.estimator.state(now, self.governor.steer), self.frame

    def drive(self, now: float) -> Drive:
        """The drive to send at `now`."""
        ego = self.estimator.state(now, self.governor.steer)
        drive = self.governor.drive(self.setpoint, now - self.command_time, self.estimator.pose_age(now),
                                    0.0 if ego is None else ego.speed, now - self.last_drive)
        self.last_drive = now
        return drive

    def sent(self, drive: Drive) -> str | None:
        """A drive went out: its sequence number moves on; returns the Diagnostics note when its reason
        changed ("" for driving again), None when it did not."""
        self.drives += 1
        if drive.reason is self.reason:
            return None
        self.reason = drive.reason
        return "" if drive.reason is DriveReason.DRIVE else f"zero speed: {drive.reason.value}"

    def perceive(self, now: float) -> Frame | None:
        """The next perception frame of the other cars near the ego; None before the first ego pose."""
        ego = self.estimator.state(now, self.governor.steer)
        if ego is None:
            return None
        self.frame += 1
        return Frame(self.frame, self.others.objects(now, ego, self.perception_range), ego)
