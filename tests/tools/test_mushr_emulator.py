"""The MuSHR car emulator, the oracle of the MuSHR tests, on its own: its wire bytes against the ROS formats
(struct-packed by hand here, and through rosbags' bag writers and readers), its keys against the zenoh bridges'
mapping with ROS's own md5sums, its car (the mux timeout, the VESC's speed loop, the servo's rate), its command
stream figures, and its publishers and subscriber on a real Zenoh session."""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import Writer as Bag2Writer

from common.transport import open_session
from services.vehicle_bridge.profiles import MUSHR
from tools.mushr_emulator import (
    DRIVE_STAMPED,
    MUX_TIMEOUT,
    ODOMETRY,
    POSE_STAMPED,
    SPEED_TIME_CONSTANT,
    CommandStream,
    Emulator,
    RosLink,
    parse_args,
)

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "mushr_track.json"
# the md5sums ROS 1 itself gives these types (`rosmsg md5`), which zenoh-bridge-ros1 puts in every key
MD5 = {POSE_STAMPED: "d3812c3cbc69362b77dc0b19b345f8f5", ODOMETRY: "cd5e73d190d741a2f92e81eda573aca7",
       DRIVE_STAMPED: "1fd5d7f58889cefd44d29f6653240d0c"}


def quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def ros1_string(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def cdr_string(s: str, at: int) -> tuple[bytes, int]:
    """A CDR string at body offset `at` (4-aligned): uint32 length with the NUL, the bytes, the NUL."""
    pad = -at % 4
    raw = b"\0" * pad + struct.pack("<I", len(s) + 1) + s.encode() + b"\0"
    return raw, at + len(raw)


def cdr_align8(at: int) -> bytes:
    return b"\0" * (-at % 8)


# -- wire bytes, packed by hand ------------------------------------------------------------------------------------
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9])
def test_ros1_pose_and_odometry_are_the_ros_serialisation(yaw):
    link = RosLink("1", None)
    # Header: uint32 seq, time (uint32 sec, uint32 nsec), string frame_id; Pose: Point (3 float64), Quaternion (4)
    want = (struct.pack("<III", 7, 12, 500_000_000) + ros1_string("map")
            + struct.pack("<7d", 1.25, -3.5, 0.0, *quaternion(yaw)))
    assert link.pose_stamped(1.25, -3.5, yaw, 12.5, 7) == want
    # Odometry: Header, child_frame_id, PoseWithCovariance (Pose, float64[36]), TwistWithCovariance (6 + [36])
    want = (struct.pack("<III", 8, 12, 250_000_000) + ros1_string("odom") + ros1_string("base_link")
            + struct.pack("<7d", 1.25, -3.5, 0.0, *quaternion(yaw)) + bytes(8 * 36)
            + struct.pack("<6d", 0.75, 0.0, 0.0, 0.0, 0.0, -0.125) + bytes(8 * 36))
    assert link.odometry(1.25, -3.5, yaw, 0.75, -0.125, 12.25, 8) == want


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9])
def test_ros2_pose_and_odometry_are_little_endian_cdr(yaw):
    link = RosLink("2", None)
    # encapsulation CDR_LE; Header: int32 sec, uint32 nanosec, string; float64s aligned to 8 from the body's start
    head = struct.pack("<iI", 12, 500_000_000)
    frame, at = cdr_string("map", len(head))
    body = head + frame + cdr_align8(at) + struct.pack("<7d", 1.25, -3.5, 0.0, *quaternion(yaw))
    assert link.pose_stamped(1.25, -3.5, yaw, 12.5, 7) == b"\x00\x01\x00\x00" + body
    head = struct.pack("<iI", 12, 250_000_000)
    frame, at = cdr_string("odom", len(head))
    child, at = cdr_string("base_link", at)
    body = (head + frame + child + cdr_align8(at) + struct.pack("<7d", 1.25, -3.5, 0.0, *quaternion(yaw))
            + bytes(8 * 36) + struct.pack("<6d", 0.75, 0.0, 0.0, 0.0, 0.0, -0.125) + bytes(8 * 36))
    assert link.odometry(1.25, -3.5, yaw, 0.75, -0.125, 12.25, 8) == b"\x00\x01\x00\x00" + body


def test_a_drive_packed_by_hand_decodes_in_either_format():
    # AckermannDriveStamped: Header, then float32 steering_angle, steering_angle_velocity, speed, acceleration, jerk
    ros1 = struct.pack("<III", 3, 40, 0) + ros1_string("base_link") + struct.pack("<5f", -0.25, 0.0, 0.5, 1.5, 0.0)
    head = struct.pack("<iI", 40, 0)
    frame, at = cdr_string("base_link", len(head))
    ros2 = b"\x00\x01\x00\x00" + head + frame + b"\0" * (-at % 4) + struct.pack("<5f", -0.25, 0.0, 0.5, 1.5, 0.0)
    for version, payload in (("1", ros1), ("2", ros2)):
        msg = RosLink(version, None).decode(payload, DRIVE_STAMPED)
        assert (msg.drive.speed, msg.drive.steering_angle, msg.drive.acceleration) == (0.5, -0.25, 1.5)
        assert (msg.header.stamp.sec, msg.header.frame_id) == (40, "base_link")


# -- keys --------------------------------------------------------------------------------------------------------
def test_ros1_keys_carry_the_datatype_in_hex_the_ros_md5sum_the_bridge_namespace_and_the_topic():
    for namespace, in_key in ((None, "*"), ("lab", "lab")):
        link = RosLink("1", namespace)
        for msgtype, md5 in MD5.items():
            datatype, digest, ns, topic = link.key("/car2/vesc/odom", msgtype).split("/", 3)
            assert bytes.fromhex(datatype).decode() == msgtype.replace("/msg/", "/")
            assert (digest, ns, topic) == (md5, in_key, "car2/vesc/odom")


def test_ros2_keys_are_the_topic_under_the_bridge_namespace():
    assert RosLink("2", None).key("/car/vesc/odom", ODOMETRY) == "car/vesc/odom"
    assert RosLink("2", "/fleet/").key("/car/vesc/odom", ODOMETRY) == "fleet/car/vesc/odom"


# -- through rosbags' bag files ----------------------------------------------------------------------------------
@pytest.mark.parametrize("version", ["1", "2"])
def test_the_streams_recorded_in_a_bag_replay_through_rosbags_reader(version, tmp_path):
    """What `rosbag record` / `ros2 bag record` would keep of the emulator's streams reads back in ROS tools: the
    bag carries the type's definition (and, for ROS 1, its md5sum), the reader builds its own types from it."""
    link = RosLink(version, None)
    drive = link.t[DRIVE_STAMPED](header=link.header(3.0, 2, "base_link"),
                                  drive=link.t["ackermann_msgs/msg/AckermannDrive"](
                                      steering_angle=0.125, steering_angle_velocity=0.0, speed=0.5,
                                      acceleration=1.0, jerk=0.0))
    streams = {"/car/particle_filter/inferred_pose": (POSE_STAMPED, link.pose_stamped(1.5, 2.5, 0.3, 3.0, 2)),
               "/car/vesc/odom": (ODOMETRY, link.odometry(1.5, 2.5, 0.3, 0.8, 0.1, 3.0, 2)),
               "/car/mux/ackermann_cmd_mux/input/navigation": (DRIVE_STAMPED, link.encode(drive, DRIVE_STAMPED))}
    bag = tmp_path / ("run.bag" if version == "1" else "run")
    writer = Bag1Writer(bag) if version == "1" else Bag2Writer(bag, version=9)
    with writer:
        for topic, (msgtype, payload) in streams.items():
            conn = writer.add_connection(topic, msgtype, typestore=link.store)
            writer.write(conn, 3_000_000_000, payload)
    seen = {}
    with AnyReader([bag]) as reader:  # types from the bag alone, no typestore given
        for conn, _, raw in reader.messages():
            if version == "1":
                assert conn.digest == MD5[conn.msgtype]
            seen[conn.topic] = reader.deserialize(raw, conn.msgtype)
    pose, odom, cmd = (seen[t] for t in streams)
    assert (pose.pose.position.x, pose.pose.position.y, pose.header.frame_id) == (1.5, 2.5, "map")
    assert pose.pose.orientation.z == pytest.approx(math.sin(0.15)) and pose.header.stamp.sec == 3
    assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z, odom.child_frame_id) == (0.8, 0.1, "base_link")
    assert (cmd.drive.speed, cmd.drive.steering_angle) == (0.5, 0.125)


# -- the command stream's figures ---------------------------------------------------------------------------------
def test_the_command_stream_summary_counts_the_silences_at_both_ends():
    c = CommandStream(arrivals=[1.0, 1.02, 1.1, 1.12], sent=[5.0, 5.02, 5.1, 5.12], speeds=[0.5] * 4)
    s = c.summary(begin=0.9, end=1.5)
    assert s["received"] == 4 and s["rate_hz"] == pytest.approx(3 / 0.12)
    assert s["max_gap_ms"] == pytest.approx(380.0)  # from the last drive to the end
    assert s["max_send_gap_ms"] == pytest.approx(80.0) and s["span_s"] == pytest.approx(0.12)
    assert CommandStream().summary(0.0, 1.0)["max_gap_ms"] is None  # no figure without two drives


# -- the car and its Zenoh side -----------------------------------------------------------------------------------
@pytest.fixture
def emulator(zenoh_settings, tmp_path):
    args = parse_args(["--connect", zenoh_settings.connect[0], "--scenario", str(SCENARIO), "--ros", "1",
                       "--car-name", "car", "--obstacle-cars", "car2,car3,car4", "--report",
                       str(tmp_path / "r.json"), "--seed", "0"])
    session = open_session(zenoh_settings.model_copy(update={"namespace": "ego"}))
    try:
        yield Emulator(args, session)
    finally:
        session.close()


def _drive(link: RosLink, speed: float, steer: float, stamp: float = 1.0) -> bytes:
    t = link.t
    return link.encode(t[DRIVE_STAMPED](header=link.header(stamp, 0, "base_link"), drive=t[
        "ackermann_msgs/msg/AckermannDrive"](steering_angle=steer, steering_angle_velocity=0.0, speed=speed,
                                            acceleration=0.0, jerk=0.0)), DRIVE_STAMPED)


def test_the_emulator_publishes_the_ros_bytes_on_the_bridge_keys_and_takes_drives_from_its_key(
        emulator, zenoh_settings, wait_for):
    link = emulator.link
    got: dict[str, list[bytes]] = {}
    with open_session(zenoh_settings.model_copy(update={"namespace": "ego"})) as peer:
        def keep(sample: zenoh.Sample) -> None:
            got.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

        subs = [peer.declare_subscriber(link.key(topic, msgtype), keep)
                for topic, msgtype in (("/car/particle_filter/inferred_pose", POSE_STAMPED),
                                       ("/car/vesc/odom", ODOMETRY), ("/car2/particle_filter/inferred_pose",
                                                                      POSE_STAMPED))]
        wait_for(lambda: emulator.publish(time.monotonic()) or len(got) == 3, timeout=20.0, every=0.05,
                 what="the emulator's pose, odometry and another car's pose")
        st = emulator.world.car.state
        pose = link.decode(got[next(k for k in got if k.endswith("car/particle_filter/inferred_pose"))][0],
                           POSE_STAMPED)
        # base_link, the rear axle: pose_to_com behind the centre the world integrates
        assert pose.pose.position.x == pytest.approx(st.x - MUSHR.pose_to_com * math.cos(st.yaw))
        assert pose.pose.position.y == pytest.approx(st.y - MUSHR.pose_to_com * math.sin(st.yaw))
        odom = link.decode(got[next(k for k in got if k.endswith("vesc/odom"))][0], ODOMETRY)
        assert odom.child_frame_id == "base_link" and odom.twist.twist.linear.x == pytest.approx(st.speed)
        for s in subs:
            s.undeclare()
        drive_key = link.key("/car/mux/ackermann_cmd_mux/input/navigation", DRIVE_STAMPED).replace("/*/", "/fcp/")

        def put_both() -> bool:  # until the emulator's subscription has reached the router
            peer.put(drive_key, _drive(link, 0.6, -0.1))
            peer.put(drive_key, b"\x01\x02 not a drive")
            return emulator.commands.rejected >= 1 and len(emulator.commands.speeds) >= 1

        wait_for(put_both, timeout=20.0, every=0.05, what="the drive and the rejected payload")
        assert (emulator.commands.speed, emulator.commands.steer) == (pytest.approx(0.6), pytest.approx(-0.1))


def test_the_car_tracks_the_drive_with_the_vesc_lag_and_stops_when_the_mux_times_out(emulator):
    veh = emulator.scenario.ego.vehicle
    emulator.commands.speed, emulator.commands.steer = 1.0, 0.2
    now = 100.0
    emulator.last_arrival = now
    speeds, steers = [], []
    for k in range(15):  # 0.15 s, within the mux timeout
        emulator.step(now + 0.01 * k)
        speeds.append(emulator.world.car.state.speed)
        steers.append(emulator.world.car.state.steer)
    # first order towards 1 m/s with τ = 0.1 s, its rate capped at max_accel
    assert np.all(np.diff(speeds) <= veh.max_accel * 0.01 + 1e-9) and 0.2 < speeds[-1] < 1.0
    assert speeds[0] == pytest.approx(min(1.0 / SPEED_TIME_CONSTANT, veh.max_accel) * 0.01, rel=0.05)
    # the servo turns at most steer_rate_max, up to the 0.2 rad asked (within the vehicle's limit)
    assert np.all(np.abs(np.diff(steers)) <= MUSHR.steer_rate_max * 0.01 + 1e-9)
    assert steers[-1] == pytest.approx(min(0.2, veh.max_steer), abs=1e-9)
    braking = [emulator.world.car.state.speed]
    for k in range(60):  # no drive since 0.15 s ago, so past the mux's 0.2 s from the first step: speed 0
        emulator.step(now + 0.15 + MUX_TIMEOUT + 0.01 * k)
        braking.append(emulator.world.car.state.speed)
    assert np.all(np.diff(braking) < 0.0) and np.all(np.diff(braking) >= -veh.max_decel * 0.01 - 1e-9)
    assert braking[-1] < 0.01
