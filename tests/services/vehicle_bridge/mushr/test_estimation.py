"""The MuSHR cars' states from poses and odometry (`services/vehicle_bridge/mushr/estimation.py`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.model import ObjectKind
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr.estimation import EgoEstimator, OdomSample, OtherCars, PoseSample
from services.vehicle_bridge.profiles import MUSHR

CONFIG = MushrConfig().scaled(MUSHR.vehicle.scale)


# -- estimation --------------------------------------------------------------------------------------
def test_ego_state_at_the_centre_of_mass_with_odometry_speed():
    est = EgoEstimator(MUSHR, CONFIG)
    assert est.state(0.0, 0.0) is None and est.pose_age(5.0) == math.inf
    est.on_pose(PoseSample(x=1.0, y=2.0, yaw=math.pi / 2, stamp=10.0), now=100.0)
    est.on_odom(OdomSample(speed=0.6, yaw_rate=0.0, stamp=10.0), now=100.0)
    ego = est.state(100.05, steer=0.0)
    assert ego.x == pytest.approx(1.0) and ego.y == pytest.approx(2.0 + MUSHR.pose_to_com)
    assert ego.speed == pytest.approx(0.6) and ego.stamp == 10.0 and est.pose_age(100.2) == pytest.approx(0.2)
    turning = est.state(100.05, steer=0.3)
    veh = MUSHR.vehicle
    assert turning.speed == pytest.approx(0.6 / math.cos(math.atan(veh.lr / veh.wheelbase * math.tan(0.3))))
    est.on_odom(OdomSample(speed=0.8, yaw_rate=0.0, stamp=10.1), now=100.1)
    assert est.state(100.1, 0.0).accel > 0


def test_ego_speed_from_poses_when_odometry_is_missing():
    est = EgoEstimator(MUSHR, CONFIG)
    for i in range(30):
        t = i * 0.025
        est.on_pose(PoseSample(x=0.7 * t, y=0.0, yaw=0.0, stamp=t), now=t)
    assert est.state(0.75, 0.0).speed == pytest.approx(0.7, rel=1e-6)


def _drive_car(cars: OtherCars, name: str, speed: float, yaw: float, noise: float, rng) -> None:
    for i in range(41):
        t = i * 0.025
        x, y = 3.0 + speed * t * math.cos(yaw), 1.0 + speed * t * math.sin(yaw)
        ex, ey = rng.normal(0.0, noise, 2)
        cars.on_pose(name, PoseSample(x=x + ex, y=y + ey, yaw=yaw, stamp=t), now=t)


def test_other_cars_static_or_dynamic_from_their_observed_speed():
    rng = np.random.default_rng(0)
    cars = OtherCars(["car2", "car3", "car4"], MUSHR, CONFIG)
    _drive_car(cars, "car2", 0.0, 0.0, 0.01, rng)
    _drive_car(cars, "car3", 0.5, math.pi, 0.01, rng)
    objs = {o.id: o for o in cars.objects(1.0)}
    assert set(objs) == {"car2", "car3"}  # car4 never seen
    assert objs["car2"].speed == 0.0
    assert objs["car3"].speed == pytest.approx(0.5, abs=0.05)
    for o in objs.values():
        assert o.kind is ObjectKind.VEHICLE and (o.length, o.width) == (MUSHR.vehicle.length, MUSHR.vehicle.width)
    c3 = objs["car3"]
    assert c3.x == pytest.approx(3.0 - 0.5 - MUSHR.pose_to_com, abs=0.05)  # centre ahead of its base_link
    assert cars.objects(1.0 + CONFIG.lost_car_after + 0.1)[1].speed == 0.0  # not heard of: static where last seen
    from common.model import EgoState
    far = EgoState(x=20.0, y=0.0, yaw=0.0, speed=0.0)
    assert cars.objects(1.0, far, max_range=8.0) == []
