"""The bridge's view of a MuSHR car (`services/vehicle_bridge/mushr/car.py`), as the bridge node drives it."""

from __future__ import annotations

import pytest

from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr.car import MushrCar
from services.vehicle_bridge.mushr.estimation import PoseSample
from services.vehicle_bridge.mushr.governor import DriveReason, Setpoint
from services.vehicle_bridge.profiles import MUSHR

CONFIG = MushrConfig().scaled(MUSHR.vehicle.scale)


# -- the car as the bridge node drives it (MushrCar) --------------------------------------------------
def test_mushr_car_drives_perceives_and_notes_each_change_of_reason_once():
    car = MushrCar(MUSHR, CONFIG, ["car2"], perception_range=8.0)
    assert car.perceive(0.0) is None  # no ego pose yet: no frame
    first = car.drive(0.0)
    assert first.reason is DriveReason.NO_COMMAND and car.sent(first) == "zero speed: no command"
    assert car.sent(car.drive(0.02)) is None and car.drives == 2  # same reason: no new note
    ego, frame = car.pose(PoseSample(x=1.0, y=0.0, yaw=0.0, stamp=0.03), 0.03)
    assert ego is not None and frame == 0
    assert ego.x == pytest.approx(1.0 + MUSHR.pose_to_com)  # the centre of mass, ahead of base_link
    car.others.on_pose("car2", PoseSample(x=4.0, y=0.0, yaw=0.0, stamp=0.03), 0.03)
    seen = car.perceive(0.04)
    assert seen is not None and seen.frame == 1 and [o.id for o in seen.objects] == ["car2"]
    assert car.pose(PoseSample(x=1.0, y=0.0, yaw=0.0, stamp=0.05), 0.05)[1] == 1  # the state carries frame 1
    car.command(Setpoint(speed=0.8, accel=1.0, steer=0.1, stop=False), 0.05)
    go = car.drive(0.06)
    assert go.reason is DriveReason.DRIVE and go.speed > 0.0 and car.sent(go) == ""
    assert car.drive(0.06 + CONFIG.command_timeout + 0.01).reason is DriveReason.LOST_POSE  # no pose since 0.05
