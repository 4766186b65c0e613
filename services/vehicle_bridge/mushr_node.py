"""The vehicle bridge's `mushr` backend: the planner's keys on one side, a MuSHR car's ROS topics
(through zenoh-bridge-ros1 or zenoh-bridge-ros2dds on the car) on the other.

Route and road from the scenario (`BridgeOutputs`); VehicleState on every ego pose; ObjectList (the other
cars) at the scenario's perception rate; AckermannDriveStamped at `MushrConfig.command_rate_hz` — zero speed
without a fresh Command or pose, and on shutdown. The car's rules and ROS encoding: `services.vehicle_bridge.mushr`.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable
from functools import partial
from typing import TypeVar

from common import topics
from common.messages import CommandMsg, VehicleParams
from common.scenario import Scenario
from common.transport import ServiceRuntime
from nodekit.serving import serve
from nodekit.threads import start_loop
from services.vehicle_bridge import mushr
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.cycle import Schedule
from services.vehicle_bridge.outputs import SERVICE, BridgeOutputs
from services.vehicle_bridge.profiles import VehicleProfile

SHUTDOWN_REPEATS = 3  # zero-speed drives sent on shutdown, in case one is lost
ROS_QUEUE = 64  # ROS messages parked per input key before the oldest are dropped
T = TypeVar("T")
R = TypeVar("R")


class MushrNode:
    """The ROS inputs and the Command into `MushrCar`, under one lock (the worker and the timer thread share it)."""

    def __init__(self, rt: ServiceRuntime, scenario: Scenario, args: argparse.Namespace,
                 profile: VehicleProfile, config: MushrConfig):
        self.rt, self.scenario, self.config = rt, scenario, config
        self.codec = codec = mushr.RosCodec(mushr.RosVersion(args.ros), args.ros_bridge_namespace)
        source = mushr.PoseSource(args.pose_source)
        car = mushr.CarTopics.of(args.car_name, source)
        self.lock = threading.Lock()
        self.car = mushr.MushrCar(profile, config, list(args.obstacle_cars), scenario.perception.range)
        self.out = BridgeOutputs(rt, scenario, VehicleParams.from_vehicle(profile.vehicle))
        self.drive_pub = rt.raw_publisher(codec.key(car.command, mushr.DRIVE_STAMPED), express=True)
        rt.subscribe_latest(topics.command(rt.namespace), CommandMsg, self.on_command)
        # queued, not latest: every pose counts for the speed fits, and every bad payload is counted
        rt.subscribe_foreign(codec.key(car.pose, mushr.POSE_STAMPED), codec.decode_pose, self.on_pose, ROS_QUEUE)
        rt.subscribe_foreign(codec.key(car.odom, mushr.ODOMETRY), codec.decode_odom,
                             lambda odom: self.locked(self.car.estimator.on_odom, odom), ROS_QUEUE)
        for name in args.obstacle_cars:
            key = codec.key(mushr.CarTopics.of(name, source).pose, mushr.POSE_STAMPED)
            rt.subscribe_foreign(key, codec.decode_pose, partial(self.locked, partial(self.car.others.on_pose, name)),
                                 ROS_QUEUE)
        rt.set_stats(notes=[f"waiting for {car.pose}"])

    def locked(self, update: Callable[[T, float], R], value: T) -> R:
        """`update(value, now)` under the lock."""
        with self.lock:
            return update(value, time.monotonic())

    def on_command(self, msg: CommandMsg) -> None:
        self.locked(self.car.command, mushr.Setpoint(speed=msg.speed, accel=msg.accel, steer=msg.steer, stop=msg.stop))

    def on_pose(self, pose: mushr.PoseSample) -> None:
        ego, frame = self.locked(self.car.pose, pose)
        if ego is not None:
            self.out.state(ego, frame)

    def send(self, drive: mushr.Drive) -> None:
        self.drive_pub(self.codec.drive_payload(drive, time.time(), self.car.drives))
        note = self.car.sent(drive)
        if note is not None:
            self.rt.log.info("drive: %s", drive.reason.value)
            self.rt.set_stats(notes=[note] if note else [])

    def loop(self, stop: threading.Event) -> None:
        """Drives at the command rate, perception frames at the scenario's rate, the route at 1 Hz."""
        jobs = (self.drive, self.perceive, lambda _: self.out.route())
        schedule = Schedule([1.0 / self.config.command_rate_hz, 1.0 / self.scenario.perception.rate_hz, 1.0],
                            time.monotonic())
        while not stop.is_set():
            now = time.monotonic()
            for i in schedule.due(now):
                try:
                    jobs[i](now)
                except Exception:  # a failed publish must not end the command stream
                    self.rt.log.exception("vehicle bridge timer")
            stop.wait(max(schedule.next - time.monotonic(), 0.0))

    def drive(self, now: float) -> None:
        with self.lock:
            drive = self.car.drive(now)
        self.send(drive)

    def perceive(self, now: float) -> None:
        with self.lock:
            frame = self.car.perceive(now)
        if frame is not None:
            self.out.objects(frame.frame, frame.objects, frame.ego)

    def shutdown(self) -> None:
        with self.lock:
            drive = self.car.governor.shutdown()
        for _ in range(SHUTDOWN_REPEATS):
            self.send(drive)


def serve_mushr(parser: argparse.ArgumentParser, args: argparse.Namespace, scenario: Scenario,
                profile: VehicleProfile, config: MushrConfig) -> int:
    """Serve the backend until SIGINT/SIGTERM (exit codes as `nodekit.serve`)."""

    def start(rt: ServiceRuntime, node: MushrNode) -> Callable[[], None]:
        node.out.serve_route()
        return start_loop(node.loop, f"{SERVICE}-mushr", then=node.shutdown)

    return serve(SERVICE, parser, args, lambda rt, _: MushrNode(rt, scenario, args, profile, config),
                 on_start=start, config=config)
