"""Vehicle bridge node: the simulated car and world on Zenoh (backend `sim`), or a MuSHR car (`mushr`).

Publishes the route (at start, at 1 Hz, and as a queryable), the vehicle state at 50 Hz and
perception frames at the scenario's rate, all in simulated time; applies Commands. The world
is frozen at t = 0 until the first command that follows a path (or `--start-timeout`), then a
real-time loop thread steps it (`ScenarioRun.tick`) paced by the wall clock × `--time-scale`.
At the scenario's end it writes the figure and the report, announces `scenario_end`, and keeps
the car stopped until SIGINT/SIGTERM. The `mushr` backend is `services.vehicle_bridge.mushr_node`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path as FilePath

import zenoh
from pydantic import ValidationError

from common import topics
from common.codec import ENCODING, encode
from common.messages import (
    AdminEventMsg,
    CommandMsg,
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ObjectListMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import PathStatus
from common.plotting import plot_run
from common.scenario import ScenarioError, load_scenario
from common.transport import (
    ServiceRuntime,
)
from runtime.node_common import node_parser, positive, serve
from services.vehicle_bridge.config import MushrConfig, SimConfig
from services.vehicle_bridge.mushr import PoseSource, RosVersion, ros_name
from services.vehicle_bridge.mushr_node import serve_mushr
from services.vehicle_bridge.profiles import MUSHR
from services.vehicle_bridge.runner import ScenarioRun, Tick
from services.vehicle_bridge.sim import ActuatorCommand

SERVICE = "vehicle_bridge"
MAX_LAG = 0.25  # [s] of simulated time the loop may fall behind before it stops trying to catch up


class BridgeNode:
    """The run, guarded by one lock: the worker (commands, planner outputs) and the loop thread share it."""

    def __init__(self, rt: ServiceRuntime, run: ScenarioRun, args: argparse.Namespace):
        self.rt, self.run, self.args = rt, run, args
        v = rt.namespace
        self.lock = threading.Lock()
        self.ref_pub = rt.publisher(topics.reference(v), ReferencePathMsg)
        self.state_pub = rt.publisher(topics.vehicle_state(v), VehicleStateMsg)
        self.objects_pub = rt.publisher(topics.objects(v), ObjectListMsg)
        self.events_pub = rt.publisher(topics.events(v, SERVICE), AdminEventMsg)
        self.reference = ReferencePathMsg.from_scenario(run.scenario, Header.for_cycle(0))
        self.frame = 0  # latest perception frame id
        self.end_thread: threading.Thread | None = None
        rt.set_stats(state="waiting", notes=["frozen at t=0 until a command that follows a path"])

    # -- worker thread ------------------------------------------------------------------
    def on_command(self, msg: CommandMsg) -> None:
        with self.lock:
            self.run.apply(ActuatorCommand(accel=msg.accel, steer=msg.steer, speed_target=msg.speed))
            if not self.run.started and msg.path_cycle is not None:
                self.run.start()
                self.rt.set_stats(state="running", notes=[])

    def on_path(self, msg: LocalPathMsg) -> None:
        with self.lock:
            ms = self.run.observe_path(msg.header.cycle, PathStatus(msg.status), msg.to_path(), time.time_ns())
        if ms is not None:
            self.rt.observe_latency("objects_to_path", ms)

    def on_corridor(self, msg: CorridorMsg) -> None:
        with self.lock:
            self.run.observe_corridor(msg.to_corridor())

    def on_obstacles(self, msg: FrenetObstaclesMsg) -> None:
        with self.lock:
            self.run.observe_scene(msg.to_scene())

    def on_reference_query(self, query: zenoh.Query) -> None:
        """Zenoh thread: the message is built once, so answering never waits on the node."""
        try:
            query.reply(topics.reference(self.rt.namespace), encode(self.reference), encoding=zenoh.Encoding(ENCODING))
        finally:
            query.drop()

    # -- the real-time loop -----------------------------------------------------------------
    def loop(self, stop: threading.Event) -> None:
        run, dt, scale = self.run, self.run.dt, self.args.time_scale
        self.reference = self.ref_pub.put(self.reference)
        begin = next_ref = time.monotonic()
        base, base_steps = begin, 0  # wall time at which tick `base_steps` is due
        lags, warned = 0, -math.inf
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_ref:
                self.ref_pub.put(self.reference)
                next_ref += 1.0
            due = base_steps + int((now - base) * scale / dt) + 1 - run.steps
            if due * dt > MAX_LAG:  # overloaded or suspended: run slower than asked rather than burst
                base, base_steps, due = now, run.steps, 1
                lags += 1
                if now - warned > 10.0:
                    self.rt.log.warning("the simulation fell behind the wall clock %d× (running slower)", lags)
                    warned = now
            for _ in range(max(due, 0)):
                with self.lock:
                    if not run.started and now - begin > self.args.start_timeout:
                        run.start()
                        self.rt.set_stats(state="running", notes=["started on --start-timeout, no path yet"])
                    tick = run.tick()
                self._publish(tick)
                if tick.finished:
                    self.end_thread = threading.Thread(target=self._end, name=f"{SERVICE}-end", daemon=True)
                    self.end_thread.start()
            wake = base + (run.steps - base_steps) * dt / scale
            stop.wait(max(wake - time.monotonic(), 0.001))

    def _publish(self, tick: Tick) -> None:
        vehicle = self.run.scenario.ego.vehicle
        if tick.perception is not None:
            p = tick.perception
            self.frame = p.frame
            sent = self.objects_pub.put(ObjectListMsg.from_perception(p.objects, p.ego, Header.for_cycle(p.frame)))
            with self.lock:
                self.run.published(p.frame, sent.header.stamp_ns)
        if tick.state is not None:
            self.state_pub.put(VehicleStateMsg.from_ego(tick.state, vehicle, Header.for_cycle(self.frame)))

    def _end(self) -> None:
        """Score, plot, write the report (atomically, last: its existence means the run is done), announce."""
        run, args = self.run, self.args
        report = run.finish()
        if args.plot is not None:
            verdict = "passed" if report.passed else "FAILED"
            plot_run(run.frames, run.trajectory, run.scenario, run.ref,
                     f"{run.scenario.name} — {run.planner} (distributed): {verdict}", args.plot)
        if args.report is not None:
            tmp = args.report.with_name(f".{args.report.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(report.model_dump(), indent=2))
            os.replace(tmp, args.report)
        detail = {"passed": str(report.passed).lower(), "report": "" if args.report is None else str(args.report)}
        self.events_pub.put(AdminEventMsg(header=Header.for_cycle(self.frame), service=SERVICE,
                                          instance=self.rt.instance, event="scenario_end", detail=detail))
        self.rt.set_stats(state="ended", notes=[f"scenario_end passed={report.passed}"])
        print(f"scenario_end passed={report.passed}", flush=True)


def _parser() -> argparse.ArgumentParser:
    parser = node_parser(SERVICE, __doc__.splitlines()[0])
    parser.add_argument("--bridge", choices=("sim", "mushr"), default="sim", help="backend (default: sim)")
    parser.add_argument("--scenario", type=FilePath, required=True, metavar="FILE", help="scenario JSON")
    parser.add_argument("--time-scale", type=positive, default=1.0, metavar="X",
                        help="simulated seconds per wall second (default 1.0)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the world and perception noise "
                        "(default: the scenario's)")
    parser.add_argument("--report", type=FilePath, default=None, metavar="R.json", help="write the run report here")
    parser.add_argument("--plot", type=FilePath, default=None, metavar="P.png", help="write the run figure here")
    parser.add_argument("--start-timeout", type=positive, default=30.0, metavar="S",
                        help="start the world after this long without a command that follows a path [s] (default 30)")
    parser.add_argument("--config", type=FilePath, default=None, metavar="FILE",
                        help="SimConfig JSON (sim), MushrConfig JSON (mushr)")
    m = parser.add_argument_group("mushr backend")
    m.add_argument("--ros", choices=[v.value for v in RosVersion], default="1",
                   help="1: zenoh-bridge-ros1 keys, ROS 1 payloads; 2: zenoh-bridge-ros2dds keys, CDR (default 1)")
    m.add_argument("--car-name", type=_ros_name, default="car", help="the ego car's ROS name (default car)")
    m.add_argument("--obstacle-cars", type=_car_list, default=[], metavar="car2,car3",
                   help="other cars whose poses are the obstacles")
    m.add_argument("--pose-source", choices=[p.value for p in PoseSource], default="particle_filter",
                   help="particle_filter/inferred_pose (the car) or car_pose (mushr_sim)")
    m.add_argument("--ros-bridge-namespace", default=None, metavar="NS",
                   help="the car bridge's namespace (default: * for ROS 1, none for ROS 2)")
    return parser


def _ros_name(text: str) -> str:
    try:
        return ros_name(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _car_list(text: str) -> list[str]:
    names = [_ros_name(n.strip()) for n in text.split(",") if n.strip()]
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"repeated car name in {text!r}")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    model = MushrConfig if args.bridge == "mushr" else SimConfig
    config = model() if args.bridge == "sim" else MushrConfig().scaled(MUSHR.vehicle.scale)
    if args.config is not None:
        try:
            config = model.model_validate({**config.model_dump(), **json.loads(args.config.read_text())})
        except (OSError, ValueError, TypeError, ValidationError) as err:
            parser.error(f"--config {args.config}: {str(err).splitlines()[0]}")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f"fcp service {SERVICE}: {err}", file=sys.stderr)
        return 2
    if args.bridge == "mushr":
        if args.car_name in args.obstacle_cars:
            parser.error(f"--obstacle-cars lists the ego car {args.car_name!r}")
        return serve_mushr(parser, args, scenario, MUSHR, config)

    def build(rt: ServiceRuntime, _: dict[str, object]) -> BridgeNode:
        v = rt.namespace
        node = BridgeNode(rt, ScenarioRun(scenario, seed=args.seed, config=config), args)
        rt.subscribe_latest(topics.command(v), CommandMsg, node.on_command)
        rt.subscribe_queue(topics.local_path(v), LocalPathMsg, node.on_path, maxlen=64)  # every cycle counts
        rt.subscribe_latest(topics.corridor(v), CorridorMsg, node.on_corridor)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, node.on_obstacles)
        return node

    def start_loop(rt: ServiceRuntime, node: BridgeNode):
        queryable = rt.session.declare_queryable(topics.reference(rt.namespace), node.on_reference_query)
        stop = threading.Event()
        loop = threading.Thread(target=node.loop, args=(stop,), name=f"{SERVICE}-loop", daemon=True)
        loop.start()

        def cleanup() -> None:
            stop.set()
            loop.join(timeout=2.0)
            if node.end_thread is not None:
                node.end_thread.join(timeout=5.0)  # a report half written is worse than a late exit
            queryable.undeclare()

        return cleanup

    return serve(SERVICE, parser, args, build, on_start=start_loop, config=config)
