"""The vehicle bridge's `mushr` backend: the planner's keys on one side, a MuSHR car's ROS topics
(through zenoh-bridge-ros1 or zenoh-bridge-ros2dds on the car) on the other.

Route and road from the scenario (at start, at 1 Hz, and as a queryable); VehicleState on every
ego pose; ObjectList (the other cars) at the scenario's perception rate; AckermannDriveStamped
from a timer at `MushrConfig.command_rate_hz` — zero speed without a fresh Command or a fresh
pose, and on shutdown. Algorithm and ROS encoding live in `services.vehicle_bridge.mushr`.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from functools import partial

import zenoh

from common import topics
from common.codec import ENCODING, encode
from common.messages import CommandMsg, Header, ObjectListMsg, ReferencePathMsg, VehicleParams, VehicleStateMsg
from common.scenario import Scenario
from common.transport import ServiceRuntime
from runtime.node_common import serve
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
    RosVersion,
    Setpoint,
)
from services.vehicle_bridge.profiles import VehicleProfile

SHUTDOWN_REPEATS = 3  # zero-speed drives sent on shutdown, in case one is lost
ROS_QUEUE = 64  # ROS messages parked per input key before the oldest are dropped


class MushrNode:
    """Latest ROS inputs and tracker command under one lock (the worker and the timer thread share them)."""

    def __init__(self, rt: ServiceRuntime, scenario: Scenario, args: argparse.Namespace,
                 profile: VehicleProfile, config: MushrConfig):
        self.rt, self.scenario, self.profile, self.config = rt, scenario, profile, config
        v = rt.namespace
        self.codec = RosCodec(RosVersion(args.ros), args.ros_bridge_namespace)
        self.pose_source = PoseSource(args.pose_source)
        self.car = CarTopics.of(args.car_name, self.pose_source)
        self.other_names = list(args.obstacle_cars)
        self.lock = threading.Lock()
        self.estimator = EgoEstimator(profile, config)
        self.others = OtherCars(self.other_names, profile, config)
        self.governor = DriveGovernor(profile, config)
        self.params = VehicleParams.from_vehicle(profile.vehicle)
        self.ref_pub = rt.publisher(topics.reference(v), ReferencePathMsg)
        self.state_pub = rt.publisher(topics.vehicle_state(v), VehicleStateMsg)
        self.objects_pub = rt.publisher(topics.objects(v), ObjectListMsg)
        self.reference = ReferencePathMsg.from_scenario(scenario, Header.for_cycle(0))
        self.drive_key = self.codec.key(self.car.command, DRIVE_STAMPED)
        self.drive_pub = rt.session.declare_publisher(self.drive_key, express=True)
        self.setpoint: Setpoint | None = None
        self.command_time = -math.inf  # time.monotonic() of the newest Command
        self.last_drive = -math.inf  # time.monotonic() of the previous drive
        self.frame = 0  # latest perception frame id
        self.drives = 0
        self.reason: DriveReason | None = None

    def subscribe(self) -> None:
        rt, codec = self.rt, self.codec
        rt.subscribe_latest(topics.command(rt.namespace), CommandMsg, self.on_command)
        # queued, not latest: every pose counts for the speed fits, and every bad payload is counted
        rt.subscribe_foreign(codec.key(self.car.pose, POSE_STAMPED), codec.decode_pose, self.on_pose, ROS_QUEUE)
        rt.subscribe_foreign(codec.key(self.car.odom, ODOMETRY), codec.decode_odom, self.on_odom, ROS_QUEUE)
        for name in self.other_names:
            key = codec.key(CarTopics.of(name, self.pose_source).pose, POSE_STAMPED)
            rt.subscribe_foreign(key, codec.decode_pose, partial(self.on_other, name), ROS_QUEUE)
        rt.set_stats(notes=[f"waiting for {self.car.pose}"])

    # -- worker thread ---------------------------------------------------------------------
    def on_command(self, msg: CommandMsg) -> None:
        with self.lock:
            self.setpoint = Setpoint(speed=msg.speed, accel=msg.accel, steer=msg.steer, stop=msg.stop)
            self.command_time = time.monotonic()

    def on_pose(self, pose: PoseSample) -> None:
        now = time.monotonic()
        with self.lock:
            self.estimator.on_pose(pose, now)
            ego, frame = self.estimator.state(now, self.governor.steer), self.frame
        self.state_pub.put(VehicleStateMsg.from_ego(ego, self.params, Header.for_cycle(frame)))

    def on_odom(self, odom: OdomSample) -> None:
        with self.lock:
            self.estimator.on_odom(odom, time.monotonic())

    def on_other(self, name: str, pose: PoseSample) -> None:
        with self.lock:
            self.others.on_pose(name, pose, time.monotonic())

    def on_reference_query(self, query: zenoh.Query) -> None:
        """Zenoh thread: the message is built once, so answering never waits on the node."""
        try:
            query.reply(topics.reference(self.rt.namespace), encode(self.reference), encoding=zenoh.Encoding(ENCODING))
        finally:
            query.drop()

    # -- the timer thread ------------------------------------------------------------------
    def send(self, drive: Drive) -> None:
        self.drive_pub.put(self.codec.drive_payload(drive, time.time(), self.drives))
        self.drives += 1
        if drive.reason is not self.reason:
            self.reason = drive.reason
            self.rt.log.info("drive: %s", drive.reason.value)
            self.rt.set_stats(notes=[] if drive.reason is DriveReason.DRIVE else [f"zero speed: {drive.reason.value}"])

    def drive_now(self, now: float) -> Drive:
        with self.lock:
            ego = self.estimator.state(now, self.governor.steer)
            drive = self.governor.drive(self.setpoint, now - self.command_time, self.estimator.pose_age(now),
                                        0.0 if ego is None else ego.speed, now - self.last_drive)
            self.last_drive = now
        return drive

    def perceive(self, now: float) -> None:
        with self.lock:
            ego = self.estimator.state(now, self.governor.steer)
            if ego is None:
                return
            objects = self.others.objects(now, ego, self.scenario.perception.range)
            self.frame += 1
            frame = self.frame
        self.objects_pub.put(ObjectListMsg.from_perception(objects, ego, Header.for_cycle(frame)))

    def loop(self, stop: threading.Event) -> None:
        """Drives at the command rate, perception frames at the scenario's rate, the route at 1 Hz."""
        periods = (1.0 / self.config.command_rate_hz, 1.0 / self.scenario.perception.rate_hz, 1.0)
        jobs = (lambda now: self.send(self.drive_now(now)), self.perceive, lambda _: self.ref_pub.put(self.reference))
        due = [time.monotonic()] * 3
        while not stop.is_set():
            now = time.monotonic()
            for i, job in enumerate(jobs):
                if now >= due[i]:
                    try:
                        job(now)
                    except Exception:  # a failed publish must not end the command stream
                        self.rt.log.exception("vehicle bridge timer")
                    due[i] += periods[i]
                    if due[i] < now:  # fell behind (a stall): restart the cadence rather than burst
                        due[i] = now + periods[i]
            stop.wait(max(min(due) - time.monotonic(), 0.0))

    def shutdown(self) -> None:
        with self.lock:
            drive = self.governor.shutdown()
        for _ in range(SHUTDOWN_REPEATS):
            self.send(drive)
        self.drive_pub.undeclare()


def serve_mushr(parser: argparse.ArgumentParser, args: argparse.Namespace, scenario: Scenario,
                profile: VehicleProfile, config: MushrConfig) -> int:
    """Serve the backend until SIGINT/SIGTERM (exit codes as `runtime.node_common.serve`)."""

    def build(rt: ServiceRuntime, _: dict[str, object]) -> MushrNode:
        node = MushrNode(rt, scenario, args, profile, config)
        node.subscribe()
        return node

    def start(rt: ServiceRuntime, node: MushrNode):
        queryable = rt.session.declare_queryable(topics.reference(rt.namespace), node.on_reference_query)
        node.reference = node.ref_pub.put(node.reference)
        stop = threading.Event()
        timer = threading.Thread(target=node.loop, args=(stop,), name="vehicle_bridge-mushr", daemon=True)
        timer.start()

        def cleanup() -> None:
            stop.set()
            timer.join(timeout=2.0)
            node.shutdown()
            queryable.undeclare()

        return cleanup

    return serve("vehicle_bridge", parser, args, build, on_start=start, config=config)
