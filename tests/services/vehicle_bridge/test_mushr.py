"""MuSHR ROS interface: golden bytes and keys, rosbags round trips, malformed payloads, the drive
governor, the state estimate, the other cars, and the MuSHR profile."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.model import ObjectKind
from common.scenario import load_scenario
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.mushr import (
    DRIVE_STAMPED,
    ODOMETRY,
    POSE_STAMPED,
    CarTopics,
    Drive,
    DriveGovernor,
    DriveReason,
    EgoEstimator,
    OdomSample,
    OtherCars,
    PoseSample,
    PoseSource,
    RosCodec,
    RosDecodeError,
    RosVersion,
    Setpoint,
    ros1_key,
    ros2_key,
)
from services.vehicle_bridge.profiles import MUSHR, profile
from tools.mushr_emulator import RosLink

ROOT = Path(__file__).resolve().parents[3]
ROS1, ROS2 = RosCodec(RosVersion.ROS1), RosCodec(RosVersion.ROS2)
CONFIG = MushrConfig().scaled(MUSHR.vehicle.scale)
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


# -- profile and config ------------------------------------------------------------------------------
def test_mushr_profile_matches_the_track_scenario():
    veh = MUSHR.vehicle
    assert profile("mushr") is MUSHR
    assert 0.29 <= veh.wheelbase <= 0.33 and veh.max_steer == 0.34 and MUSHR.cruise_speed <= 1.0
    sc = load_scenario(ROOT / "scenarios" / "mushr_track.json")
    assert sc.ego.vehicle == veh and sc.ego.cruise_speed == MUSHR.cruise_speed
    assert all((o.length, o.width) == (veh.length, veh.width) for o in sc.obstacles if o.kind == "vehicle")
    with pytest.raises(KeyError):
        profile("f1tenth")


def test_mushr_config_scales_only_its_speed_threshold():
    c = MushrConfig()
    s = c.scaled(0.1)
    assert s.static_speed == pytest.approx(0.1 * c.static_speed)
    assert s.model_dump(exclude={"static_speed"}) == c.model_dump(exclude={"static_speed"})


# -- the car as the bridge node drives it (MushrCar) --------------------------------------------------
def test_mushr_car_drives_perceives_and_notes_each_change_of_reason_once():
    from services.vehicle_bridge.mushr import MushrCar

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
