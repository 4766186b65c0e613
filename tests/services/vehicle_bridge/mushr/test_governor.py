"""The tracker's Commands as MuSHR drives (`services/vehicle_bridge/mushr/governor.py`)."""

from __future__ import annotations

import math

import pytest

from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr.governor import Drive, DriveGovernor, DriveReason, Setpoint
from services.vehicle_bridge.profiles import MUSHR

CONFIG = MushrConfig().scaled(MUSHR.vehicle.scale)


# -- the drive governor ---------------------------------------------------------------------------
def _governor() -> DriveGovernor:
    return DriveGovernor(MUSHR, CONFIG)


def test_zero_speed_without_command_on_a_lost_pose_and_a_stale_command():
    g = _governor()
    go = Setpoint(speed=0.8, accel=1.0, steer=0.2, stop=False)
    assert g.drive(None, math.inf, 0.0, 0.0, 0.02).reason is DriveReason.NO_COMMAND
    for _ in range(20):
        moving = g.drive(go, 0.01, 0.01, 0.5, 0.02)
    assert moving.speed > 0 and moving.reason is DriveReason.DRIVE
    lost = g.drive(go, 0.01, CONFIG.pose_timeout + 1e-3, 0.5, 0.02)
    assert lost == Drive(0.0, 0.2, 0.0, DriveReason.LOST_POSE)  # steering held
    assert g.drive(go, CONFIG.command_timeout + 1e-3, 0.01, 0.5, 0.02).reason is DriveReason.STALE_COMMAND
    assert g.drive(go, CONFIG.command_timeout - 1e-3, CONFIG.pose_timeout - 1e-3, 0.5, 0.02).speed > 0
    stop = g.drive(Setpoint(0.0, -2.0, 0.1, stop=True), 0.0, 0.0, 0.5, 0.02)
    assert stop.speed == 0.0 and stop.reason is DriveReason.STOP
    assert g.shutdown() == Drive(0.0, 0.1, 0.0, DriveReason.SHUTDOWN)
    assert CONFIG.pose_timeout + 1.0 / CONFIG.command_rate_hz <= 0.3  # zero speed within 300 ms of the last pose


def test_drives_are_clamped_to_the_car():
    g, veh = _governor(), MUSHR.vehicle
    wild = Setpoint(speed=9.0, accel=50.0, steer=-2.0, stop=False)
    speeds = []
    for _ in range(200):
        d = g.drive(wild, 0.0, 0.0, speeds[-1] if speeds else 0.0, 0.02)
        speeds.append(d.speed)
        assert abs(d.steering_angle) <= veh.max_steer and d.steering_angle == -veh.max_steer
        assert 0.0 <= d.speed <= veh.max_speed and d.acceleration <= max(veh.max_accel, veh.max_decel)
    assert speeds[-1] == veh.max_speed
    for _ in range(100):
        back = g.drive(Setpoint(speed=0.0, accel=-50.0, steer=0.0, stop=False), 0.0, 0.0, 0.0, 0.02)
        assert back.speed >= 0.0
    assert back.speed == 0.0  # braked to a stop, never reversing


def test_speed_setpoint_integrates_the_acceleration_and_stays_near_the_car():
    g = _governor()
    accel, dt = 1.0, 0.02
    d = None
    for _ in range(25):  # 0.5 s at 1 m/s² with a car that follows the setpoint
        d = g.drive(Setpoint(speed=0.0, accel=accel, steer=0.0, stop=False), 0.0, 0.0, d.speed if d else 0.0, dt)
    assert d.speed == pytest.approx(0.5, abs=1e-9)
    lead = max(MUSHR.vehicle.max_accel, MUSHR.vehicle.max_decel) * CONFIG.speed_lead
    for _ in range(100):  # a car that does not move: the setpoint stops at the lead
        d = g.drive(Setpoint(speed=0.0, accel=accel, steer=0.0, stop=False), 0.0, 0.0, 0.0, dt)
    assert d.speed == pytest.approx(lead)
