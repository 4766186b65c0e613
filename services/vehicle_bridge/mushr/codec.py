"""The MuSHR car's ROS messages through rosbags, in ROS 1 serialisation or CDR: drives out, poses and odometry in.

ackermann_msgs is registered from its .msg definitions below (its ROS 1 md5 is 1fd5d7f58889cefd44d29f6653240d0c).
Bytes in, typed values out; no Zenoh, no files.
"""

from __future__ import annotations

import math
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from common.codec import DecodeError
from services.vehicle_bridge.mushr.estimation import OdomSample, PoseSample
from services.vehicle_bridge.mushr.governor import Drive, DriveReason
from services.vehicle_bridge.mushr.topics import (
    DRIVE,
    DRIVE_STAMPED,
    ODOMETRY,
    POSE_STAMPED,
    RosVersion,
    ros1_datatype,
    ros1_key,
    ros2_key,
)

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

_MAX_COORD = 1e6  # [m] beyond this a pose is garbage, not a place


class RosDecodeError(DecodeError):
    """A ROS payload that does not decode to a sane message of the expected type."""



def ackermann_types() -> dict[str, Any]:
    """rosbags type definitions of ackermann_msgs/AckermannDrive and AckermannDriveStamped."""
    types = dict(get_types_from_msg(ACKERMANN_DRIVE_MSG, DRIVE))
    types.update(get_types_from_msg(ACKERMANN_DRIVE_STAMPED_MSG, DRIVE_STAMPED))
    return types



def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw [rad] of a quaternion (rotation about z of its heading)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))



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

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.version is RosVersion.ROS1:
            return bytes(self.typestore.serialize_ros1(msg, msgtype))
        return bytes(self.typestore.serialize_cdr(msg, msgtype, little_endian=True))

    def deserialize(self, payload: bytes, msgtype: str) -> Any:
        """The rosbags message; RosDecodeError for bytes that are not one."""
        try:
            if self.version is RosVersion.ROS1:
                return self.typestore.deserialize_ros1(payload, msgtype)
            return self.typestore.deserialize_cdr(payload, msgtype)
        except Exception as err:  # noqa: BLE001 — rosbags raises SerdeError, but junk reaches struct/unicode errors too
            raise RosDecodeError(f"not a {ros1_datatype(msgtype)}: {str(err).splitlines()[0][:120]}") from None

    def header(self, stamp: float, seq: int, frame_id: str) -> Any:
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


def _seconds(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9

