"""Vehicle bridge node: the simulated car and world on Zenoh (backend `sim`), or a MuSHR car (`mushr`).

Publishes the route, the vehicle state and perception frames in simulated time (`BridgeOutputs`), applies
Commands; a loop thread steps the world in real time × `--time-scale` (`RealTimeWorld`). At the scenario's
end it writes the figure and the report, announces `scenario_end`, and keeps the car stopped until
SIGINT/SIGTERM. The `mushr` backend is `services.vehicle_bridge.mushr_node`.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable

from common import topics
from common.messages import CommandMsg, CorridorMsg, FrenetObstaclesMsg, LocalPathMsg
from common.model import PathStatus
from common.plotting import plot_run
from common.transport import ServiceRuntime
from runtime.node_common import serve, start_loop, write_json_atomic
from services.vehicle_bridge import flags
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.cycle import RealTimeWorld
from services.vehicle_bridge.mushr_node import serve_mushr
from services.vehicle_bridge.outputs import SERVICE, BridgeOutputs
from services.vehicle_bridge.profiles import MUSHR
from services.vehicle_bridge.runner import ScenarioRun
from services.vehicle_bridge.sim import ActuatorCommand


class BridgeNode:
    """The run, guarded by one lock: the worker (commands, planner outputs) and the loop thread share it."""

    def __init__(self, rt: ServiceRuntime, run: ScenarioRun, args: argparse.Namespace):
        self.rt, self.run, self.args = rt, run, args
        self.lock = threading.Lock()
        self.world = RealTimeWorld(run, args.time_scale, args.start_timeout, time.monotonic())
        self.out = BridgeOutputs(rt, run.scenario, run.scenario.ego.vehicle)
        self.end_thread: threading.Thread | None = None
        v = rt.namespace
        rt.subscribe_latest(topics.command(v), CommandMsg, self.on_command)
        rt.subscribe_queue(topics.local_path(v), LocalPathMsg, self.on_path, maxlen=64)  # every cycle counts
        rt.subscribe_latest(topics.corridor(v), CorridorMsg, self.observe)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, self.observe)
        rt.set_stats(state="waiting", notes=["frozen at t=0 until a command that follows a path"])

    def on_command(self, msg: CommandMsg) -> None:
        command = ActuatorCommand(accel=msg.accel, steer=msg.steer, speed_target=msg.speed)
        with self.lock:
            started = self.world.command(command, follows_path=msg.path_cycle is not None)
        if started:
            self.rt.set_stats(state="running", notes=[])

    def on_path(self, msg: LocalPathMsg) -> None:
        with self.lock:
            ms = self.run.observe_path(msg.header.cycle, PathStatus(msg.status), msg.to_path(), time.time_ns())
        if ms is not None:
            self.rt.observe_latency("objects_to_path", ms)

    def observe(self, msg: CorridorMsg | FrenetObstaclesMsg) -> None:
        with self.lock:
            self.run.observe(msg.to_corridor() if isinstance(msg, CorridorMsg) else msg.to_scene())

    def loop(self, stop: threading.Event) -> None:
        """The loop thread: the steps due, published outside the lock; the end's outputs on a thread of their own."""
        self.out.serve_route()
        with self.lock:
            self.world.begin_at(time.monotonic())
        while not stop.is_set():
            with self.lock:
                wake = self.world.wake(time.monotonic())
            if wake.route:
                self.out.route()
            if wake.started_on_timeout:
                self.rt.set_stats(state="running", notes=["started on --start-timeout, no path yet"])
            if wake.lag_warning is not None:
                self.rt.log.warning("the simulation fell behind the wall clock %d× (running slower)", wake.lag_warning)
            for tick in wake.ticks:
                sent = self.out.publish(tick)
                if sent is not None:
                    with self.lock:
                        self.run.published(*sent)
                if tick.finished:
                    self.end_thread = threading.Thread(target=self._end, name=f"{SERVICE}-end", daemon=True)
                    self.end_thread.start()
            stop.wait(max(self.world.next_wake() - time.monotonic(), 0.001))

    def wait_end(self) -> None:
        if self.end_thread is not None:  # a report half written is worse than a late exit
            self.end_thread.join(timeout=5.0)

    def _end(self) -> None:
        """Score, plot, write the report (atomically, last: its existence means the run is done), announce."""
        run, args, report = self.run, self.args, self.run.finish()
        if args.plot is not None:
            plot_run(run.frames, run.trajectory, run.scenario, run.ref, f"{run.scenario.name} — {run.planner} "
                     f"(distributed): {'passed' if report.passed else 'FAILED'}", args.plot)
        if args.report is not None:
            write_json_atomic(args.report, report.model_dump())
        self.out.event("scenario_end", self.out.frame, passed=str(report.passed).lower(),
                       report="" if args.report is None else str(args.report))
        self.rt.set_stats(state="ended", notes=[f"scenario_end passed={report.passed}"])
        print(f"scenario_end passed={report.passed}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = flags.parser(__doc__.splitlines()[0])
    args = parser.parse_args(argv)
    config, scenario = flags.load(args, parser)
    if isinstance(config, MushrConfig):
        return serve_mushr(parser, args, scenario, MUSHR, config)

    def build(rt: ServiceRuntime, _: dict[str, object]) -> BridgeNode:
        return BridgeNode(rt, ScenarioRun(scenario, seed=args.seed, config=config), args)

    def start(rt: ServiceRuntime, node: BridgeNode) -> Callable[[], None]:
        return start_loop(node.loop, f"{SERVICE}-loop", then=node.wait_end)

    return serve(SERVICE, parser, args, build, on_start=start, config=config)
