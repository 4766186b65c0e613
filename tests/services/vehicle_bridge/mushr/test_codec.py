"""The MuSHR car's ROS messages through rosbags (`services/vehicle_bridge/mushr/codec.py`): golden bytes, round trips
with the emulator's, malformed payloads."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.vehicle_bridge.mushr.codec import RosCodec, RosDecodeError
from services.vehicle_bridge.mushr.estimation import OdomSample
from services.vehicle_bridge.mushr.governor import Drive, DriveReason
from services.vehicle_bridge.mushr.topics import DRIVE_STAMPED, ODOMETRY, POSE_STAMPED, RosVersion
from tools.mushr_emulator import RosLink

ROS1, ROS2 = RosCodec(RosVersion.ROS1), RosCodec(RosVersion.ROS2)

f32 = st.floats(-100.0, 100.0, allow_nan=False, width=32)


# -- golden bytes and keys ---------------------------------------------------------------------
def test_ros1_md5sums_are_the_ros_ones():
    assert ROS1.md5(DRIVE_STAMPED) == "1fd5d7f58889cefd44d29f6653240d0c"
    assert ROS1.md5(POSE_STAMPED) == "d3812c3cbc69362b77dc0b19b345f8f5"
    assert ROS1.md5(ODOMETRY) == "cd5e73d190d741a2f92e81eda573aca7"


def test_ros1_drive_golden_bytes():
    drive = Drive(speed=0.5, steering_angle=-0.25, acceleration=1.5, reason=DriveReason.DRIVE)
    payload = ROS1.drive_payload(drive, stamp=12.5, seq=7, frame_id="base_link")
    # Header: uint32 seq, time (uint32 sec, uint32 nsec), string (uint32 length, bytes); then 5 float32.
    want = struct.pack("<IIII9s5f", 7, 12, 500_000_000, 9, b"base_link", -0.25, 0.0, 0.5, 1.5, 0.0)
    assert payload == want


def test_cdr_drive_golden_bytes_start_with_the_encapsulation_header():
    drive = Drive(speed=0.5, steering_angle=-0.25, acceleration=1.5, reason=DriveReason.DRIVE)
    payload = ROS2.drive_payload(drive, stamp=12.5, frame_id="base_link")
    assert payload[:4] == bytes.fromhex("00010000")  # CDR, little endian
    # Header: int32 sec, uint32 nanosec, string (uint32 length incl. NUL, bytes); pad to 4; 5 float32.
    body = struct.pack("<iII10s2x5f", 12, 500_000_000, 10, b"base_link\0", -0.25, 0.0, 0.5, 1.5, 0.0)
    assert payload[4:] == body
    for msgtype, msg in ((POSE_STAMPED, RosLink("2", None).pose_stamped(1, 2, 0.3, 5.0, 0)),
                         (ODOMETRY, RosLink("2", None).odometry(1, 2, 0.3, 0.7, 0.1, 5.0, 0))):
        assert msg[:4] == b"\x00\x01\x00\x00", msgtype


def test_the_emulator_reads_the_keys_the_same_way():
    for version in ("1", "2"):
        codec, link = RosCodec(RosVersion(version)), RosLink(version, None)
        for topic, msgtype in (("/car/vesc/odom", ODOMETRY), ("/car3/particle_filter/inferred_pose", POSE_STAMPED),
                               ("/car/mux/ackermann_cmd_mux/input/navigation", DRIVE_STAMPED)):
            assert codec.key(topic, msgtype) == link.key(topic, msgtype)


# -- round trips -------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(speed=f32, steer=f32, accel=f32, stamp=st.floats(0, 2e9), seq=st.integers(0, 2**32 - 1),
       version=st.sampled_from(list(RosVersion)))
def test_drive_round_trips_through_rosbags(speed, steer, accel, stamp, seq, version):
    codec = RosCodec(version)
    payload = codec.drive_payload(Drive(speed, steer, accel, DriveReason.DRIVE), stamp, seq)
    msg = codec.typestore.deserialize_ros1(payload, DRIVE_STAMPED) if version is RosVersion.ROS1 else \
        codec.typestore.deserialize_cdr(payload, DRIVE_STAMPED)
    assert (msg.drive.speed, msg.drive.steering_angle, msg.drive.acceleration) == (speed, steer, accel)
    assert abs(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - stamp) < 1e-6 * max(1.0, stamp)
    back = codec.decode_drive(payload)
    assert (back.speed, back.steering_angle, back.acceleration) == (speed, steer, accel)
    again = codec.serialize(msg, DRIVE_STAMPED)
    assert again == payload


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-500, 500), y=st.floats(-500, 500), yaw=st.floats(-3.14, 3.14), speed=st.floats(-3, 3),
       version=st.sampled_from(["1", "2"]))
def test_pose_and_odometry_from_the_emulator_decode(x, y, yaw, speed, version):
    codec, link = RosCodec(RosVersion(version)), RosLink(version, None)
    p = codec.decode_pose(link.pose_stamped(x, y, yaw, 1234.5, 3))
    assert p.x == pytest.approx(x) and p.y == pytest.approx(y) and p.stamp == pytest.approx(1234.5)
    assert math.cos(p.yaw - yaw) == pytest.approx(1.0, abs=1e-9)
    o = codec.decode_odom(link.odometry(x, y, yaw, speed, 0.2, 99.0, 4))
    assert o == OdomSample(speed=pytest.approx(speed), yaw_rate=pytest.approx(0.2), stamp=pytest.approx(99.0))


# -- malformed payloads ------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(junk=st.binary(max_size=200), version=st.sampled_from(list(RosVersion)))
def test_random_bytes_are_rejected_or_decode_to_a_sane_pose(junk, version):
    codec = RosCodec(version)
    try:
        p = codec.decode_pose(junk)
    except RosDecodeError:
        return
    assert all(math.isfinite(v) for v in (p.x, p.y, p.yaw))  # the rare junk that parses is still a pose


@pytest.mark.parametrize("version", ["1", "2"])
def test_broken_poses_are_rejected(version):
    codec, link = RosCodec(RosVersion(version)), RosLink(version, None)
    good = link.pose_stamped(1.0, 2.0, 0.5, 10.0, 1)
    for bad in (good[:-3], good + b"\0" * 9, b"", b"\x07" * 5):
        with pytest.raises(RosDecodeError):
            codec.decode_pose(bad)
    t = link.t
    for position, q in (((math.nan, 0.0), (0.0, 0.0, 0.0, 1.0)), ((1.0, 2.0), (0.0, 0.0, 0.0, 0.0)),
                        ((1e9, 0.0), (0.0, 0.0, 0.0, 1.0))):
        msg = t[POSE_STAMPED](header=link.header(1.0, 0, "map"), pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=position[0], y=position[1], z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
        with pytest.raises(RosDecodeError):
            codec.decode_pose(link.encode(msg, POSE_STAMPED))
    with pytest.raises(RosDecodeError):
        codec.decode_odom(good)  # a pose is not odometry
