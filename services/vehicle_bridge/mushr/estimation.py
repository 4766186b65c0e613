"""The MuSHR cars' states from their poses and odometry: the ego's (position, yaw, speed, acceleration at its centre
of mass) and the other cars' as perceived vehicles. Times injected [s]. Pure."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from common.model import EgoState, ObjectKind, PerceivedObject
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr.topics import ros_name
from services.vehicle_bridge.profiles import VehicleProfile


@dataclass(frozen=True)
class PoseSample:
    """A PoseStamped in the plane: position [m] and yaw [rad] of the car's pose frame, stamp [s]."""

    x: float
    y: float
    yaw: float
    stamp: float

    def ahead(self, distance: float) -> tuple[float, float]:
        """The point `distance` [m] ahead of the pose frame along its heading (the centre of mass, for the
        profile's `pose_to_com`) [m]."""
        return self.x + distance * math.cos(self.yaw), self.y + distance * math.sin(self.yaw)

    def forward(self, velocity: tuple[float, float] | None) -> float:
        """The map-frame velocity (vx, vy) [m/s] along the pose's heading [m/s]; 0 for none."""
        return 0.0 if velocity is None else velocity[0] * math.cos(self.yaw) + velocity[1] * math.sin(self.yaw)


@dataclass(frozen=True)
class OdomSample:
    """VESC odometry: forward speed of the pose frame [m/s], yaw rate [rad/s], stamp [s]."""

    speed: float
    yaw_rate: float
    stamp: float


class _VelocityFit:
    """Velocity [m/s] of a point from a least-squares line through its positions over a time window."""

    def __init__(self, window: float):
        self.window = window
        self._samples: deque[tuple[float, float, float]] = deque()

    def add(self, t: float, x: float, y: float) -> None:
        if self._samples and t <= self._samples[-1][0]:
            return  # a repeated or out-of-order stamp carries no motion
        self._samples.append((t, x, y))
        while self._samples and self._samples[0][0] < t - self.window:
            self._samples.popleft()

    def velocity(self) -> tuple[float, float] | None:
        """(vx, vy), None with fewer than 3 samples or under a fifth of the window."""
        if len(self._samples) < 3:
            return None
        a = np.asarray(self._samples)
        t = a[:, 0] - a[:, 0].mean()
        span = t[-1] - t[0]
        if span < 0.2 * self.window:
            return None
        tt = float(t @ t)
        return float(t @ a[:, 1]) / tt, float(t @ a[:, 2]) / tt


class EgoEstimator:
    """The ego's state from its pose (position, yaw) and VESC odometry (speed); speed from the poses
    while odometry is missing; acceleration a low-passed derivative of the speed."""

    def __init__(self, profile: VehicleProfile, config: MushrConfig):
        self.profile, self.config = profile, config
        self.pose: PoseSample | None = None
        self.pose_time = -math.inf  # bridge clock at its arrival [s]
        self.odom: OdomSample | None = None
        self.odom_time = -math.inf
        self.accel = 0.0
        self._fit = _VelocityFit(config.speed_window)
        self._last_speed: tuple[float, float] | None = None  # (stamp, speed) of the previous estimate

    def on_pose(self, pose: PoseSample, now: float) -> None:
        self.pose, self.pose_time = pose, now
        self._fit.add(pose.stamp, pose.x, pose.y)

    def on_odom(self, odom: OdomSample, now: float) -> None:
        prev = self.odom
        self.odom, self.odom_time = odom, now
        if prev is not None and odom.stamp > prev.stamp:
            dt = odom.stamp - prev.stamp
            rate = (odom.speed - prev.speed) / dt
            self.accel += (rate - self.accel) * (1.0 - math.exp(-dt / self.config.accel_time_constant))

    def pose_age(self, now: float) -> float:
        return now - self.pose_time

    def state(self, now: float, steer: float) -> EgoState | None:
        """The ego at its centre of mass; None before the first pose. `steer`: the last commanded δ [rad]."""
        p = self.pose
        if p is None:
            return None
        veh = self.profile.vehicle
        beta = veh.slip_angle(steer)
        if self.odom is not None and now - self.odom_time <= self.config.odom_timeout:
            rear = self.odom.speed  # the VESC measures the wheels; the centre of mass moves at v_rear / cos β
            speed, accel = rear / math.cos(beta), self.accel
        else:
            v = self._fit.velocity()  # the pose frame moves along the heading
            rear = p.forward(v)
            speed, accel = rear / math.cos(beta), 0.0
        x, y = p.ahead(self.profile.pose_to_com)
        return EgoState(x=x, y=y, yaw=p.yaw, speed=max(speed, 0.0), steer=steer, accel=accel, stamp=p.stamp)


@dataclass
class _Car:
    pose: PoseSample
    time: float  # bridge clock at the pose's arrival [s]
    fit: _VelocityFit


class OtherCars:
    """The other MuSHR cars, by name: their latest poses and velocities as perceived vehicles."""

    def __init__(self, names: list[str], profile: VehicleProfile, config: MushrConfig):
        self.names = [ros_name(n) for n in names]
        self.profile, self.config = profile, config
        self._cars: dict[str, _Car] = {}

    def on_pose(self, name: str, pose: PoseSample, now: float) -> None:
        car = self._cars.get(name)
        if car is None:
            car = self._cars[name] = _Car(pose, now, _VelocityFit(self.config.speed_window))
        car.pose, car.time = pose, now
        car.fit.add(pose.stamp, pose.x, pose.y)

    def objects(self, now: float, ego: EgoState | None = None, max_range: float = math.inf
                ) -> list[PerceivedObject]:
        """Every car seen so far (within `max_range` [m] of the ego when given): dynamic with its speed
        along its heading, or static (speed 0) when slower than `static_speed` or not heard of lately."""
        out = []
        veh = self.profile.vehicle
        for name in self.names:
            car = self._cars.get(name)
            if car is None:
                continue
            p = car.pose
            x, y = p.ahead(self.profile.pose_to_com)
            if ego is not None and math.hypot(x - ego.x, y - ego.y) > max_range:
                continue
            v = car.fit.velocity() if now - car.time <= self.config.lost_car_after else None
            speed = p.forward(v)
            if abs(speed) < self.config.static_speed:
                speed = 0.0
            out.append(PerceivedObject(id=name, kind=ObjectKind.VEHICLE, x=x, y=y, yaw=p.yaw, speed=speed,
                                       length=veh.length, width=veh.width))
        return out
