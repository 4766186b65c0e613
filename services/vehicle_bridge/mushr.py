"""The MuSHR car over its ROS interface: messages, Zenoh keys, state estimate, drive command.

MuSHR (ROS Noetic) takes `ackermann_msgs/AckermannDriveStamped` on
`/<car>/mux/ackermann_cmd_mux/input/navigation` (its mux drops an input silent for 0.2 s), and
gives `geometry_msgs/PoseStamped` on `/<car>/particle_filter/inferred_pose` (the sim:
`/<car>/car_pose`) and `nav_msgs/Odometry` on `/<car>/vesc/odom`; other cars publish the same
under their own names. Messages are (de)serialised with rosbags; ackermann_msgs is registered
from its .msg definitions below (its ROS 1 md5 is 1fd5d7f58889cefd44d29f6653240d0c).

Zenoh keys, as the bridges on the car map a topic:
- zenoh-bridge-ros1 (zenoh-plugin-ros1, `make_zenoh_key`): `hex::encode(datatype.as_bytes())`
  — the lower-case hex of the ROS 1 type name's bytes, e.g. "geometry_msgs/PoseStamped" →
  "67656f6d...", since the name holds a '/' — then the type's md5, the bridge namespace
  (`*` by default, published literally: a Zenoh put or subscription on it meets every
  namespace) and the topic without its leading and trailing '/'. Payload: the ROS 1 serialised
  message.
- zenoh-bridge-ros2dds: the topic without its leading '/' (prefixed by the bridge's
  `namespace` when one is set). Payload: CDR with its 4-byte encapsulation header; little
  endian is `00 01 00 00`.

Pure: bytes and times in, typed values out; no Zenoh, no files.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from common.codec import DecodeError
from common.model import EgoState, ObjectKind, PerceivedObject
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.profiles import VehicleProfile

# ackermann_msgs (ros-drivers/ackermann_msgs), the same text for ROS 1 and ROS 2.
ACKERMANN_DRIVE_MSG = """\
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""
ACKERMANN_DRIVE_STAMPED_MSG = """\
std_msgs/Header header
AckermannDrive drive
"""

DRIVE_STAMPED = "ackermann_msgs/msg/AckermannDriveStamped"
DRIVE = "ackermann_msgs/msg/AckermannDrive"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"

_ROS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_MAX_COORD = 1e6  # [m] beyond this a pose is garbage, not a place


class RosVersion(StrEnum):
    ROS1 = "1"  # zenoh-bridge-ros1 keys, ROS 1 serialisation
    ROS2 = "2"  # zenoh-bridge-ros2dds keys, CDR


class PoseSource(StrEnum):
    PARTICLE_FILTER = "particle_filter"  # the real car: particle_filter/inferred_pose
    SIM = "sim"  # mushr_sim: car_pose


class RosDecodeError(DecodeError):
    """A ROS payload that does not decode to a sane message of the expected type."""


def ros_name(name: str, what: str = "car name") -> str:
    """`name` if it is a valid ROS name component (letter, then letters, digits, '_'); ValueError otherwise."""
    if not _ROS_NAME.fullmatch(name):
        raise ValueError(f"{what} {name!r} is not a ROS name (a letter, then letters, digits or '_')")
    return name


@dataclass(frozen=True)
class CarTopics:
    """The ROS topics of one MuSHR car."""

    command: str
    pose: str
    odom: str

    @classmethod
    def of(cls, car: str, pose_source: PoseSource = PoseSource.PARTICLE_FILTER) -> CarTopics:
        car = ros_name(car)
        pose = "particle_filter/inferred_pose" if pose_source is PoseSource.PARTICLE_FILTER else "car_pose"
        return cls(command=f"/{car}/mux/ackermann_cmd_mux/input/navigation", pose=f"/{car}/{pose}",
                   odom=f"/{car}/vesc/odom")


def ros1_datatype(msgtype: str) -> str:
    """ROS 1 type name of a rosbags type name: "geometry_msgs/msg/PoseStamped" → "geometry_msgs/PoseStamped"."""
    pkg, _, name = msgtype.partition("/msg/")
    return f"{pkg}/{name}"


def ros1_key(datatype: str, md5: str, topic: str, bridge_namespace: str = "*") -> str:
    """zenoh-bridge-ros1's key: `<hex(datatype)>/<md5>/<bridge_namespace>/<topic without '/' at the ends>`."""
    return f"{datatype.encode().hex()}/{md5}/{bridge_namespace}/{topic.strip('/')}"


def ros2_key(topic: str, namespace: str = "") -> str:
    """zenoh-bridge-ros2dds's key: the topic without its leading '/', after the bridge's namespace if any."""
    name = topic.strip("/")
    return f"{namespace.strip('/')}/{name}" if namespace.strip("/") else name


def ackermann_types() -> dict:
    """rosbags type definitions of ackermann_msgs/AckermannDrive and AckermannDriveStamped."""
    types = dict(get_types_from_msg(ACKERMANN_DRIVE_MSG, DRIVE))
    types.update(get_types_from_msg(ACKERMANN_DRIVE_STAMPED_MSG, DRIVE_STAMPED))
    return types


# -- values ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseSample:
    """A PoseStamped in the plane: position [m] and yaw [rad] of the car's pose frame, stamp [s]."""

    x: float
    y: float
    yaw: float
    stamp: float


@dataclass(frozen=True)
class OdomSample:
    """VESC odometry: forward speed of the pose frame [m/s], yaw rate [rad/s], stamp [s]."""

    speed: float
    yaw_rate: float
    stamp: float


class DriveReason(StrEnum):
    DRIVE = "drive"  # following the tracker
    STOP = "stop"  # the tracker commands a stop
    NO_COMMAND = "no command"
    STALE_COMMAND = "stale command"  # the tracker went quiet (it also stops on a stale path)
    LOST_POSE = "lost pose"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True)
class Setpoint:
    """What the tracker asked: target speed [m/s], acceleration [m/s²], steering angle [rad], stop."""

    speed: float
    accel: float
    steer: float
    stop: bool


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
        if reason is not DriveReason.DRIVE:
            self.speed = 0.0
            return Drive(0.0, self.steer, 0.0, reason)
        self.steer = float(np.clip(setpoint.steer, -veh.max_steer, veh.max_steer))
        if setpoint.stop:
            self.speed = 0.0
            return Drive(0.0, self.steer, 0.0, DriveReason.STOP)
        accel = float(np.clip(setpoint.accel, -veh.max_decel, veh.max_accel))
        lead = max(veh.max_accel, veh.max_decel) * cfg.speed_lead
        v = min(max(self.speed + accel * min(max(dt, 0.0), cfg.speed_lead), speed - lead), speed + lead)
        self.speed = float(np.clip(v, 0.0, veh.max_speed))  # the planner never reverses
        return Drive(self.speed, self.steer, abs(accel), DriveReason.DRIVE)

    def shutdown(self) -> Drive:
        self.speed = 0.0
        return Drive(0.0, self.steer, 0.0, DriveReason.SHUTDOWN)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw [rad] of a quaternion (rotation about z of its heading)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


# -- ROS messages --------------------------------------------------------------------------
class RosCodec:
    """ROS messages of one ROS version through rosbags, and the keys the car's bridge uses."""

    def __init__(self, version: RosVersion, bridge_namespace: str | None = None):
        self.version = RosVersion(version)
        ros1 = self.version is RosVersion.ROS1
        self.bridge_namespace = bridge_namespace if bridge_namespace is not None else ("*" if ros1 else "")
        self.typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.typestore.register(ackermann_types())
        self._t = self.typestore.types

    def md5(self, msgtype: str) -> str:
        """The ROS 1 md5sum of a type."""
        return self.typestore.generate_msgdef(msgtype, ros_version=1)[1]

    def key(self, topic: str, msgtype: str) -> str:
        if self.version is RosVersion.ROS1:
            return ros1_key(ros1_datatype(msgtype), self.md5(msgtype), topic, self.bridge_namespace)
        return ros2_key(topic, self.bridge_namespace)

    def serialize(self, msg: object, msgtype: str) -> bytes:
        if self.version is RosVersion.ROS1:
            return bytes(self.typestore.serialize_ros1(msg, msgtype))
        return bytes(self.typestore.serialize_cdr(msg, msgtype, little_endian=True))

    def deserialize(self, payload: bytes, msgtype: str) -> object:
        """The rosbags message; RosDecodeError for bytes that are not one."""
        try:
            if self.version is RosVersion.ROS1:
                return self.typestore.deserialize_ros1(payload, msgtype)
            return self.typestore.deserialize_cdr(payload, msgtype)
        except Exception as err:  # noqa: BLE001 — rosbags raises SerdeError, but junk reaches struct/unicode errors too
            raise RosDecodeError(f"not a {ros1_datatype(msgtype)}: {str(err).splitlines()[0][:120]}") from None

    def header(self, stamp: float, seq: int, frame_id: str) -> object:
        sec = math.floor(stamp)
        t = self._t["builtin_interfaces/msg/Time"](sec=sec, nanosec=min(int((stamp - sec) * 1e9), 999_999_999))
        if self.version is RosVersion.ROS1:
            return self._t["std_msgs/msg/Header"](seq=seq & 0xFFFFFFFF, stamp=t, frame_id=frame_id)
        return self._t["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)

    # -- the messages the bridge uses ---------------------------------------------------------
    def drive_payload(self, drive: Drive, stamp: float, seq: int = 0, frame_id: str = "base_link") -> bytes:
        msg = self._t[DRIVE_STAMPED](
            header=self.header(stamp, seq, frame_id),
            drive=self._t[DRIVE](steering_angle=drive.steering_angle, steering_angle_velocity=0.0,
                                 speed=drive.speed, acceleration=drive.acceleration, jerk=0.0),
        )
        return self.serialize(msg, DRIVE_STAMPED)

    def decode_drive(self, payload: bytes) -> Drive:
        d = self.deserialize(payload, DRIVE_STAMPED).drive
        return Drive(speed=float(d.speed), steering_angle=float(d.steering_angle),
                     acceleration=float(d.acceleration), reason=DriveReason.DRIVE)

    def decode_pose(self, payload: bytes) -> PoseSample:
        msg = self.deserialize(payload, POSE_STAMPED)
        p, q = msg.pose.position, msg.pose.orientation
        values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        if not all(math.isfinite(v) for v in values) or max(abs(p.x), abs(p.y)) > _MAX_COORD:
            raise RosDecodeError("PoseStamped with a non-finite or far-off position or orientation")
        norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
        if abs(norm - 1.0) > 0.1:
            raise RosDecodeError(f"PoseStamped orientation is not a unit quaternion (|q| = {norm:.3g})")
        return PoseSample(x=float(p.x), y=float(p.y), yaw=yaw_of(q.x, q.y, q.z, q.w), stamp=_seconds(msg.header))

    def decode_odom(self, payload: bytes) -> OdomSample:
        msg = self.deserialize(payload, ODOMETRY)
        v, w = msg.twist.twist.linear.x, msg.twist.twist.angular.z
        if not (math.isfinite(v) and math.isfinite(w)) or abs(v) > _MAX_COORD:
            raise RosDecodeError("Odometry with a non-finite or absurd twist")
        return OdomSample(speed=float(v), yaw_rate=float(w), stamp=_seconds(msg.header))


def _seconds(header: object) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


# -- estimation ------------------------------------------------------------------------------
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


def _centre(profile: VehicleProfile, p: PoseSample) -> tuple[float, float]:
    """Centre of mass [m] of a car whose pose frame is at p."""
    return p.x + profile.pose_to_com * math.cos(p.yaw), p.y + profile.pose_to_com * math.sin(p.yaw)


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
            rear = 0.0 if v is None else v[0] * math.cos(p.yaw) + v[1] * math.sin(p.yaw)
            speed, accel = rear / math.cos(beta), 0.0
        x, y = _centre(self.profile, p)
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
            x, y = _centre(self.profile, p)
            if ego is not None and math.hypot(x - ego.x, y - ego.y) > max_range:
                continue
            v = car.fit.velocity() if now - car.time <= self.config.lost_car_after else None
            speed = 0.0 if v is None else v[0] * math.cos(p.yaw) + v[1] * math.sin(p.yaw)
            if abs(speed) < self.config.static_speed:
                speed = 0.0
            out.append(PerceivedObject(id=name, kind=ObjectKind.VEHICLE, x=x, y=y, yaw=p.yaw, speed=speed,
                                       length=veh.length, width=veh.width))
        return out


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
