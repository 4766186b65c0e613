"""The MuSHR car's ROS topics and the Zenoh keys the bridges map them to (`services/vehicle_bridge/mushr/topics.py`)."""

from __future__ import annotations

import pytest

from services.vehicle_bridge.mushr.codec import RosCodec
from services.vehicle_bridge.mushr.topics import (
    DRIVE_STAMPED,
    ODOMETRY,
    CarTopics,
    PoseSource,
    RosVersion,
    ros1_key,
    ros2_key,
)

ROS1, ROS2 = RosCodec(RosVersion.ROS1), RosCodec(RosVersion.ROS2)


def test_zenoh_bridge_keys():
    car = CarTopics.of("car")
    assert car == CarTopics(command="/car/mux/ackermann_cmd_mux/input/navigation",
                            pose="/car/particle_filter/inferred_pose", odom="/car/vesc/odom")
    assert CarTopics.of("car2", PoseSource.SIM).pose == "/car2/car_pose"
    key = ROS1.key(car.command, DRIVE_STAMPED)
    datatype, md5, namespace, topic = key.split("/", 3)
    assert bytes.fromhex(datatype).decode() == "ackermann_msgs/AckermannDriveStamped"
    assert datatype == datatype.lower() and md5 == "1fd5d7f58889cefd44d29f6653240d0c" and namespace == "*"
    assert topic == "car/mux/ackermann_cmd_mux/input/navigation"
    assert ros1_key("geometry_msgs/PoseStamped", "d3812c3cbc69362b77dc0b19b345f8f5", "/car2/car_pose/", "lab") == (
        "67656f6d657472795f6d7367732f506f73655374616d706564/d3812c3cbc69362b77dc0b19b345f8f5/lab/car2/car_pose")
    assert ROS2.key(car.odom, ODOMETRY) == "car/vesc/odom"
    assert ros2_key("/car/vesc/odom", "/fleet/") == "fleet/car/vesc/odom"
    with pytest.raises(ValueError):
        CarTopics.of("2car")
