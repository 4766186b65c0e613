"""MuSHR car-side emulator: a MuSHR-scale car and the scenario's other cars behind the Zenoh keys
and ROS encodings of zenoh-bridge-ros1 (`--ros 1`) or zenoh-bridge-ros2dds (`--ros 2`).

    python -m tools.mushr_emulator --connect tcp/127.0.0.1:7447 \\
        --scenario scenarios/mushr_track.json --ros 1 --car-name car --obstacle-cars car2,car3,car4 \\
        --duration 60 --report emulator.json

It is what the bridge's `mushr` backend meets on a car, written independently of it: every ROS
message is encoded and decoded here with rosbags only and every key formatted here (not with
`common.messages` nor `services.vehicle_bridge.mushr`), so a test over it checks the bridge
against a second reading of the formats.

The car: MuSHR's mux drops the navigation input after 0.2 s without a message (then speed 0,
as its default input), the VESC tracks the commanded speed within the car's acceleration
limits, the servo the steering angle at 3.2 rad/s; the body is a kinematic bicycle
(`simulation.world.World`, which also moves the other cars as the scenario says).
It publishes, at `--pose-rate`, the ego's PoseStamped and Odometry and every other car's
PoseStamped (those with the scenario's perception noise), all of the rear-axle `base_link`.

Its clock starts at the first drive with a speed above zero (or after `--start-timeout`), and
it runs `--duration` seconds from there. It scores the scenario on the ground truth with
`common.metrics.evaluate` (until the goal or the time limit, whichever comes first), measures
the command stream (rate, largest gap, rejected payloads) and, with `--drop-pose-after`, how
soon after its ego pose stream stops the car is told zero speed; all in `--report`.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from common.metrics import ObstacleFootprint, PlannerStats, RunLog, evaluate
from common.scenario import ScenarioError, load_scenario
from common.signals import StopRequest
from common.strict_json import write
from common.transport import TransportError, ZenohSettings, add_zenoh_args, open_session
from services.vehicle_bridge.profiles import MUSHR
from simulation.config import SimConfig
from simulation.world import ActuatorCommand, World

DT = 0.01  # [s] integration step
MUX_TIMEOUT = 0.2  # [s] ackermann_cmd_mux input timeout (mushr_base/ackermann_cmd_mux/param/mux.yaml)
SPEED_TIME_CONSTANT = 0.1  # [s] the VESC's speed loop, first order
CYCLE = 0.1  # [s] between the samples the comfort metrics use
MAX_LAG = 0.25  # [s] behind the wall clock before the emulator stops catching up

_DRIVE_MSG = "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\nfloat32 acceleration\nfloat32 jerk\n"
_STAMPED_MSG = "std_msgs/Header header\nAckermannDrive drive\n"
DRIVE_STAMPED = "ackermann_msgs/msg/AckermannDriveStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"


class RosLink:
    """The car-side bridge's view: keys per topic and type, rosbags (de)serialisation. rosbags builds its message
    classes at run time: a message is `Any` here, its fields known to ROS, not to the type checker."""

    def __init__(self, ros: str, bridge_namespace: str | None):
        self.ros1 = ros == "1"
        self.namespace = bridge_namespace if bridge_namespace is not None else ("*" if self.ros1 else "")
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        types = dict(get_types_from_msg(_DRIVE_MSG, "ackermann_msgs/msg/AckermannDrive"))
        types.update(get_types_from_msg(_STAMPED_MSG, DRIVE_STAMPED))
        self.store.register(types)
        self.t = self.store.types

    def key(self, topic: str, msgtype: str) -> str:
        name = topic.strip("/")
        if self.ros1:  # zenoh-plugin-ros1: hex::encode(datatype) / md5 / bridge namespace / topic
            datatype = msgtype.replace("/msg/", "/")
            md5 = self.store.generate_msgdef(msgtype, ros_version=1)[1]
            return f"{datatype.encode().hex()}/{md5}/{self.namespace}/{name}"
        return f"{self.namespace.strip('/')}/{name}" if self.namespace.strip("/") else name

    def encode(self, msg: object, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype, little_endian=True))

    def decode(self, payload: bytes, msgtype: str) -> Any:
        if self.ros1:
            return self.store.deserialize_ros1(payload, msgtype)
        return self.store.deserialize_cdr(payload, msgtype)

    def header(self, stamp: float, seq: int, frame: str) -> Any:
        sec = int(stamp)
        t = self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp - sec) * 1e9))
        h = self.t["std_msgs/msg/Header"]
        return h(seq=seq, stamp=t, frame_id=frame) if self.ros1 else h(stamp=t, frame_id=frame)

    def pose_stamped(self, x: float, y: float, yaw: float, stamp: float, seq: int) -> bytes:
        t = self.t
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        return self.encode(t[POSE_STAMPED](header=self.header(stamp, seq, "map"), pose=pose), POSE_STAMPED)

    def odometry(self, x: float, y: float, yaw: float, speed: float, yaw_rate: float, stamp: float, seq: int
                 ) -> bytes:
        t = self.t
        vec = t["geometry_msgs/msg/Vector3"]
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        twist = t["geometry_msgs/msg/Twist"](linear=vec(x=speed, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=yaw_rate))
        cov = np.zeros(36)
        msg = t[ODOMETRY](
            header=self.header(stamp, seq, "odom"), child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
        )
        return self.encode(msg, ODOMETRY)


@dataclass
class CommandStream:
    """Drives received: arrival times (monotonic [s]) and the latest value; rejected payloads."""

    arrivals: list[float] = field(default_factory=list)
    sent: list[float] = field(default_factory=list)  # their header stamps (the bridge's clock [s])
    speeds: list[float] = field(default_factory=list)
    speed: float = 0.0
    steer: float = 0.0
    rejected: int = 0

    def summary(self, begin: float, end: float) -> dict[str, Any]:
        """Over [begin, end] (monotonic [s]): count, mean rate, largest and 99th-percentile gap."""
        inside = [i for i, t in enumerate(self.arrivals) if begin <= t <= end]
        a = np.asarray([self.arrivals[i] for i in inside])
        sent = np.sort([self.sent[i] for i in inside])
        if a.size < 2:
            return {"received": int(a.size), "rejected": self.rejected, "rate_hz": 0.0, "max_gap_ms": None,
                    "p99_gap_ms": None, "max_send_gap_ms": None, "span_s": 0.0}
        gaps = np.diff(np.concatenate([[begin], a, [end]]))  # the silences at both ends count too
        span = float(a[-1] - a[0])
        return {"received": int(a.size), "rejected": self.rejected, "rate_hz": (a.size - 1) / span if span else 0.0,
                "max_gap_ms": float(gaps.max() * 1e3), "p99_gap_ms": float(np.percentile(gaps, 99) * 1e3),
                "max_send_gap_ms": float(np.diff(sent).max() * 1e3),  # as stamped: a stall of the sender
                "span_s": span}


class Emulator:
    def __init__(self, args: argparse.Namespace, session: zenoh.Session):
        self.args = args
        self.scenario = load_scenario(args.scenario)
        self.link = RosLink(args.ros, args.ros_bridge_namespace)
        vehicles = [o for o in self.scenario.obstacles if o.kind == "vehicle"]
        if len(args.obstacle_cars) < len(vehicles):
            raise ValueError(f"the scenario has {len(vehicles)} other cars, --obstacle-cars names "
                             f"{len(args.obstacle_cars)}")
        self.names = dict(zip((o.id for o in vehicles), args.obstacle_cars, strict=False))
        config = SimConfig(dt=DT, steer_rate_max=MUSHR.steer_rate_max, watchdog_timeout=1e9)
        self.world = World(self.scenario, seed=args.seed, config=config)
        self.rng = np.random.default_rng(self.scenario.seed if args.seed is None else args.seed)
        self.log = RunLog()
        self.lock = threading.Lock()
        self.commands = CommandStream()
        self.last_arrival = -math.inf
        self.pose_dropped_at: float | None = None  # monotonic time of the last ego pose before the drop
        self.stop_after_drop: float | None = None  # first zero-speed arrival after it
        car = args.car_name
        self.session = session
        pose_topic = "particle_filter/inferred_pose" if args.pose_source == "particle_filter" else "car_pose"
        self.ego_pose = session.declare_publisher(self.link.key(f"/{car}/{pose_topic}", POSE_STAMPED))
        self.ego_odom = session.declare_publisher(self.link.key(f"/{car}/vesc/odom", ODOMETRY))
        self.other_pose = {oid: session.declare_publisher(self.link.key(f"/{n}/{pose_topic}", POSE_STAMPED))
                           for oid, n in self.names.items()}
        drive_key = self.link.key(f"/{car}/mux/ackermann_cmd_mux/input/navigation", DRIVE_STAMPED)
        self.sub = session.declare_subscriber(drive_key, self.on_drive)
        self.seq = 0
        self.pose_last = -math.inf  # monotonic time of the last ego pose sent
        self.started_at: float | None = None
        self.scored = False
        self.scored_at: float | None = None  # monotonic time the scenario was scored (goal or time limit)

    # -- zenoh callback ----------------------------------------------------------------------
    def on_drive(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        try:
            msg = self.link.decode(sample.payload.to_bytes(), DRIVE_STAMPED)
            d, stamp = msg.drive, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            speed, steer = float(d.speed), float(d.steering_angle)
            if not (math.isfinite(speed) and math.isfinite(steer)):
                raise ValueError("non-finite drive")
        except Exception:  # noqa: BLE001 — any undecodable drive is counted, never fatal
            with self.lock:
                self.commands.rejected += 1
            return
        with self.lock:
            c = self.commands
            c.arrivals.append(now)
            c.sent.append(stamp)
            c.speeds.append(speed)
            c.speed, c.steer = speed, steer
            self.last_arrival = now
            if self.pose_dropped_at is not None and self.stop_after_drop is None and speed == 0.0:
                self.stop_after_drop = now

    # -- the car -------------------------------------------------------------------------------
    def step(self, now: float) -> None:
        veh = self.scenario.ego.vehicle
        with self.lock:
            fresh = now - self.last_arrival <= MUX_TIMEOUT
            speed_cmd, steer_cmd = (self.commands.speed, self.commands.steer) if fresh else (0.0, 0.0)
        v = self.world.car.state.speed
        accel = float(np.clip((speed_cmd - v) / SPEED_TIME_CONSTANT, -veh.max_decel, veh.max_accel))
        self.world.step(DT, ActuatorCommand(accel=accel, steer=steer_cmd, speed_target=speed_cmd))
        if not self.scored:
            self._record()

    def _record(self) -> None:
        w = self.world
        ego = w.ego_state()
        obstacles = [ObstacleFootprint(o.id, o.kind.value, o.footprint) for o in w.true_obstacles()]
        cycle = round(w.t / DT) % round(CYCLE / DT) == 0
        self.log.add(w.t, ego.x, ego.y, ego.yaw, ego.speed, obstacles, cycle)
        s = float(w.ref.to_frenet(np.array([ego.x, ego.y]))[0])
        if s >= self.scenario.goal.s or w.t >= self.scenario.time_limit - 1e-9:
            self.scored = True

    def publish(self, now: float) -> None:
        stamp, seq, off = time.time(), self.seq, MUSHR.pose_to_com
        self.seq += 1
        st, veh = self.world.car.state, self.scenario.ego.vehicle
        bx, by = st.x - off * math.cos(st.yaw), st.y - off * math.sin(st.yaw)  # base_link: the rear axle
        beta = veh.slip_angle(st.steer)
        drop = self.args.drop_pose_after
        if drop is None or self.started_at is None or now - self.started_at < drop:
            self.ego_pose.put(self.link.pose_stamped(bx, by, st.yaw, stamp, seq))
            self.pose_last = now
        elif self.pose_dropped_at is None:
            with self.lock:
                self.pose_dropped_at = self.pose_last
        yaw_rate = st.speed * math.sin(beta) / veh.lr
        self.ego_odom.put(self.link.odometry(bx, by, st.yaw, st.speed * math.cos(beta), yaw_rate, stamp, seq))
        p = self.scenario.perception
        for o in self.world.true_obstacles():
            if o.id not in self.other_pose:
                continue
            ex, ey, eyaw = self.rng.normal(0.0, 1.0, 3) * (p.position_noise_std, p.position_noise_std,
                                                           p.heading_noise_std)
            yaw = o.yaw + eyaw
            x, y = o.x + ex - off * math.cos(yaw), o.y + ey - off * math.sin(yaw)
            self.other_pose[o.id].put(self.link.pose_stamped(x, y, yaw, stamp, seq))

    def run(self, stop: StopRequest) -> dict[str, Any]:
        args = self.args
        begin = time.monotonic()
        next_pose = begin
        steps, base, base_steps = 0, begin, 0
        while not stop.is_set():
            now = time.monotonic()
            if self.started_at is None:
                with self.lock:
                    go = self.commands.speed > 0.0 and now - self.last_arrival <= MUX_TIMEOUT
                if go or now - begin > args.start_timeout:
                    self.started_at = base = now
            else:
                if now - self.started_at >= args.duration:
                    break
                if args.after_end is not None and self.scored_at is not None and now - self.scored_at >= args.after_end:
                    break
                due = base_steps + int((now - base) / DT) - steps
                if due * DT > MAX_LAG:
                    base, base_steps, due = now, steps, 1
                for _ in range(max(due, 0)):
                    self.step(now)
                    steps += 1
                if self.scored and self.scored_at is None:
                    self.scored_at = now
            if now >= next_pose:
                self.publish(now)
                next_pose = max(next_pose + 1.0 / args.pose_rate, now)
            stop.wait(max(min(next_pose, now + DT) - time.monotonic(), 0.0005))
        return self.result(time.monotonic())

    def result(self, end: float) -> dict[str, Any]:
        report = evaluate(self.log, self.scenario, self.world.ref, "fcp", PlannerStats(
            cycles=0, plan_ms_p50=0.0, plan_ms_max=0.0, fallbacks=0)).model_dump()
        with self.lock:
            stream = self.commands.summary(end if self.started_at is None else self.started_at, end)
            lost = None
            if self.pose_dropped_at is not None:
                after = [(t, v) for t, v in zip(self.commands.arrivals, self.commands.speeds, strict=True)
                         if t > self.pose_dropped_at]
                moving_late = [t for t, v in after if v > 0.0 and t - self.pose_dropped_at > 0.3]
                lost = {"stop_latency_ms": None if self.stop_after_drop is None
                        else (self.stop_after_drop - self.pose_dropped_at) * 1e3,
                        "moving_drives_after_300ms": len(moving_late)}
        report["emulator"] = {
            "ros": self.args.ros, "started": self.started_at is not None,
            "run_s": 0.0 if self.started_at is None else end - self.started_at,
            "scenario_ended": self.scored, "command_stream": stream, "pose_loss": lost,
        }
        return report


def _cars(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (tests build an `Emulator` from it without `main`)."""
    parser = argparse.ArgumentParser(prog="python -m tools.mushr_emulator",
                                     description=__doc__.splitlines()[0])
    add_zenoh_args(parser)
    parser.add_argument("--scenario", type=Path, required=True, metavar="FILE")
    parser.add_argument("--ros", choices=("1", "2"), default="1")
    parser.add_argument("--car-name", default="car")
    parser.add_argument("--obstacle-cars", type=_cars, default=[], metavar="car2,car3",
                        help="names of the scenario's other cars, in scenario order")
    parser.add_argument("--pose-source", choices=("particle_filter", "sim"), default="particle_filter")
    parser.add_argument("--ros-bridge-namespace", default=None, metavar="NS")
    parser.add_argument("--duration", type=float, default=60.0, help="run this long after the start [s] (default 60)")
    parser.add_argument("--after-end", type=float, default=None, metavar="S",
                        help="end the run S [s] after the scenario is scored (goal or time limit), before --duration")
    parser.add_argument("--start-timeout", type=float, default=120.0,
                        help="start without a moving drive after this long [s]")
    parser.add_argument("--pose-rate", type=float, default=40.0, help="pose and odometry rate [Hz] (default 40)")
    parser.add_argument("--drop-pose-after", type=float, default=None, metavar="S",
                        help="stop the ego pose stream S seconds after the start")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--report", type=Path, required=True, metavar="R.json")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        settings = ZenohSettings.from_args(args)
        session = open_session(settings)
    except (ValueError, TransportError) as err:
        print(f"mushr_emulator: {err}", file=sys.stderr)
        return 1
    stop = StopRequest()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop.on_signal)
    try:
        emulator = Emulator(args, session)
        print("ready mushr_emulator", flush=True)
        result = emulator.run(stop)
    except (ScenarioError, ValueError) as err:
        print(f"mushr_emulator: {err}", file=sys.stderr)
        return 2
    finally:
        session.close()
    write(args.report, result)
    s = result["emulator"]["command_stream"]
    print(f"mushr_emulator passed={result['passed']} collision={result['collision']} "
          f"completion={result['completion_time']} drives={s['received']} rate={s['rate_hz']:.1f} Hz "
          f"max_gap={s['max_gap_ms']} ms rejected={s['rejected']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
