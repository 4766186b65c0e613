"""Tracker node: LocalPath → speed profile; a control timer publishes Command at `--rate`.

The speed profile is planned once per new path (`SpeedPlanner.plan`); the timer runs
`Controller.step` on the latest ego state. A missing or stale path makes it command a stop.
The timer thread only schedules: every tick runs on the runtime's worker, with the handlers.
"""

from __future__ import annotations

import math
import threading
import time

from common import topics
from common.messages import (
    CommandMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import FrenetObstacle, Path, PathStatus
from common.scenario import Vehicle
from common.transport import (
    ServiceRuntime,
    TypedPublisher,
)
from runtime.node_common import node_parser, positive, serve, with_overrides
from services.tracker.config import TrackerConfig
from services.tracker.core import (
    Controller,
    SpeedDecision,
    SpeedPlanner,
    SpeedProfile,
    project,
)

SERVICE = "tracker"
_NOTABLE = (SpeedDecision.STOP, SpeedDecision.OBSTRUCTED, SpeedDecision.YIELD, SpeedDecision.FALLBACK)


class TrackerNode:
    """Latest inputs, the speed profile of the newest path, and the command of each control tick."""

    def __init__(self, rt: ServiceRuntime, pub: TypedPublisher[CommandMsg], rate_hz: float, stale_after: float,
                 overrides: dict[str, object]):
        self.rt, self.pub = rt, pub
        self.period = 1.0 / rate_hz
        self.stale_after = stale_after
        self.overrides = overrides
        self.vehicle: Vehicle | None = None
        self.cruise: float | None = None
        self.state: VehicleStateMsg | None = None
        self.dynamic: tuple[FrenetObstacle, ...] = ()
        self.static: tuple[FrenetObstacle, ...] = ()  # for the tracker's last-resort conflict stop
        self.path: Path | None = None
        self.path_msg: LocalPathMsg | None = None
        self.path_received = -math.inf  # time.monotonic() of the newest path
        self.profile: SpeedProfile | None = None
        self.planner: SpeedPlanner | None = None
        self.controller: Controller | None = None
        self.last_steer = 0.0
        self.tick_pending = threading.Event()

    # -- inputs (worker thread) ---------------------------------------------------------
    def on_reference(self, msg: ReferencePathMsg) -> None:
        self.cruise = msg.cruise_speed

    def on_state(self, msg: VehicleStateMsg) -> None:
        self.state = msg
        if self.vehicle is None:  # vehicle params never change within a run
            self.vehicle = msg.vehicle.to_vehicle()
            cfg = with_overrides(TrackerConfig.for_vehicle(self.vehicle), self.overrides)
            self.rt.config = cfg
            self.planner = SpeedPlanner(self.vehicle, cfg)
            self.controller = Controller(self.vehicle, cfg)

    def on_obstacles(self, msg: FrenetObstaclesMsg) -> None:
        self.dynamic = tuple(o.to_obstacle(msg.grid.n) for o in msg.dynamic)
        self.static = tuple(o.to_obstacle(msg.grid.n) for o in msg.static)

    def on_path(self, msg: LocalPathMsg) -> None:
        self.path_msg, self.path, self.path_received = msg, msg.to_path(), time.monotonic()
        self.rt.observe_latency("path_age", max(time.time_ns() - msg.header.stamp_ns, 0) / 1e6)
        missing = [n for n, v in (("vehicle state", self.state), ("route", self.cruise)) if v is None]
        if missing:
            self.profile = None
            self.rt.set_stats(notes=[f"waiting for {', '.join(missing)}"])
            return
        t0 = time.perf_counter()
        ego = self.state.to_ego()
        self.profile = self.planner.plan(
            self.path, PathStatus(msg.status), ego, project(self.path, ego.x, ego.y).s, self.cruise, msg.stop_s,
            self.dynamic, self.static,
        )
        self.rt.observe_latency("speed_plan", (time.perf_counter() - t0) * 1e3)
        self.rt.set_stats(notes=[])

    # -- control (worker thread, scheduled by the timer) ---------------------------------
    def tick(self) -> None:
        self.tick_pending.clear()
        t0 = time.perf_counter()
        cycle = None if self.path_msg is None else self.path_msg.header.cycle
        reason = self._stop_reason()
        if reason:
            decel = self.vehicle.max_decel if self.vehicle else 2.0 * TrackerConfig().comfort_decel
            if self.controller is not None:
                self.controller.reset()  # no integrator carried over a stop it did not command
            msg = CommandMsg(header=Header.for_cycle(cycle or 0), speed=0.0, accel=-0.5 * decel,
                             steer=self.last_steer, stop=True, reason=reason, path_cycle=cycle)
        else:
            control = self.controller.step(self.state.to_ego(), self.path, self.profile, self.period)
            decision = self.profile.decision
            stop = decision in (SpeedDecision.STOP, SpeedDecision.OBSTRUCTED) and control.speed_target <= 1e-3
            self.last_steer = control.steer
            msg = CommandMsg(header=Header.for_cycle(cycle), speed=control.speed_target, accel=control.accel,
                             steer=control.steer, stop=stop, reason=decision.value if decision in _NOTABLE else "",
                             path_cycle=cycle)
        self.pub.put(msg)
        self.rt.observe_latency("control", (time.perf_counter() - t0) * 1e3)

    def _stop_reason(self) -> str:
        if self.path is None:
            return "no path"
        if time.monotonic() - self.path_received > self.stale_after:
            return "stale path"
        if self.state is None:
            return "no vehicle state"
        if self.profile is None:
            return "no speed profile"
        return ""

    def run_timer(self, stop: threading.Event) -> None:
        """Timer thread: schedule a tick every period on the worker (one at a time, none piled up)."""
        deadline = time.monotonic()
        while not stop.is_set():
            if not self.tick_pending.is_set():
                self.tick_pending.set()
                self.rt.call_soon(self.tick)
            deadline += self.period
            delay = deadline - time.monotonic()
            if delay < -self.period:  # fell behind (suspended, overloaded): don't burst to catch up
                deadline, delay = time.monotonic(), 0.0
            stop.wait(max(delay, 0.0))


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(SERVICE, __doc__.splitlines()[0], TrackerConfig)
    parser.add_argument("--rate", type=positive, default=50.0, help="command rate [Hz] (default 50)")
    parser.add_argument("--stale-after", type=positive, default=0.25,
                        help="command a stop when the newest path is older than this [s] (default 0.25)")
    args = parser.parse_args(argv)

    def build(rt: ServiceRuntime, overrides: dict[str, object]) -> TrackerNode:
        v = rt.namespace
        node = TrackerNode(rt, rt.publisher(topics.command(v), CommandMsg), args.rate, args.stale_after, overrides)
        rt.subscribe_latest(topics.reference(v), ReferencePathMsg, node.on_reference)
        rt.subscribe_latest(topics.vehicle_state(v), VehicleStateMsg, node.on_state)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, node.on_obstacles)
        rt.subscribe_latest(topics.local_path(v), LocalPathMsg, node.on_path)
        return node

    def start_timer(rt: ServiceRuntime, node: TrackerNode):
        stop = threading.Event()
        timer = threading.Thread(target=node.run_timer, args=(stop,), name=f"{SERVICE}-timer", daemon=True)
        timer.start()

        def cleanup() -> None:
            stop.set()
            timer.join(timeout=1.0)

        return cleanup

    return serve(SERVICE, parser, args, build, TrackerConfig, on_start=start_timer)
