"""The MuSHR car's ROS names and topics, and the Zenoh keys the bridges on the car map them to. Pure.

MuSHR (ROS Noetic) takes `ackermann_msgs/AckermannDriveStamped` on
`/<car>/mux/ackermann_cmd_mux/input/navigation` (its mux drops an input silent for 0.2 s), and
gives `geometry_msgs/PoseStamped` on `/<car>/particle_filter/inferred_pose` (the sim:
`/<car>/car_pose`) and `nav_msgs/Odometry` on `/<car>/vesc/odom`; other cars publish the same
under their own names.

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
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

DRIVE_STAMPED = "ackermann_msgs/msg/AckermannDriveStamped"
DRIVE = "ackermann_msgs/msg/AckermannDrive"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"

_ROS_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


class RosVersion(StrEnum):
    ROS1 = "1"  # zenoh-bridge-ros1 keys, ROS 1 serialisation
    ROS2 = "2"  # zenoh-bridge-ros2dds keys, CDR


class PoseSource(StrEnum):
    PARTICLE_FILTER = "particle_filter"  # the real car: particle_filter/inferred_pose
    SIM = "sim"  # mushr_sim: car_pose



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

