"""Tracker node: LocalPath → speed profile; a control timer publishes Command at `--rate`.

The speed profile is planned once per new path and the timer's tick commands from the latest ego
state, both by `TrackerCycle` (services/tracker/cycle.py), which also commands the stop for a
missing or stale path, or one planned from a perception frame older than `--max-frame-age`.
The timer (`start_timer`) only schedules: every tick runs on the runtime's worker, with the handlers.
"""

from __future__ import annotations

import time

from common import topics
from common.messages import CommandMsg, FrenetObstaclesMsg, Header, LocalPathMsg, ReferencePathMsg, VehicleStateMsg
from common.model import FrenetObstacle, PathStatus
from common.transport import ServiceRuntime, TypedPublisher
from runtime.node_common import node_parser, positive, serve, start_timer, with_overrides
from services.tracker.config import TrackerConfig
from services.tracker.cycle import MAX_FRAME_AGE, STALE_AFTER, TrackerCycle

SERVICE = "tracker"


class TrackerNode:
    """Latest inputs into the `TrackerCycle`, and its command on each control tick (monotonic clock)."""

    def __init__(self, rt: ServiceRuntime, pub: TypedPublisher[CommandMsg], rate_hz: float, stale_after: float,
                 overrides: dict[str, object], max_frame_age: float = MAX_FRAME_AGE):
        self.rt, self.pub = rt, pub
        self.period = 1.0 / rate_hz
        self.overrides = overrides
        self.cycle = TrackerCycle(stale_after, max_frame_age)
        self.cruise: float | None = None
        self.state: VehicleStateMsg | None = None
        self.dynamic: tuple[FrenetObstacle, ...] = ()
        self.static: tuple[FrenetObstacle, ...] = ()  # for the tracker's last-resort conflict stop
        self.path_msg: LocalPathMsg | None = None

    # -- inputs (worker thread) ---------------------------------------------------------
    def on_reference(self, msg: ReferencePathMsg) -> None:
        self.cruise = msg.cruise_speed

    def on_state(self, msg: VehicleStateMsg) -> None:
        self.state = msg
        if self.cycle.vehicle is None:  # vehicle params never change within a run
            vehicle = msg.vehicle.to_vehicle()
            cfg = with_overrides(TrackerConfig.for_vehicle(vehicle), self.overrides)
            self.rt.config = cfg
            self.cycle.configure(vehicle, cfg)

    def on_obstacles(self, msg: FrenetObstaclesMsg) -> None:
        self.dynamic = tuple(o.to_obstacle(msg.grid.n) for o in msg.dynamic)
        self.static = tuple(o.to_obstacle(msg.grid.n) for o in msg.static)

    def on_path(self, msg: LocalPathMsg) -> None:
        self.path_msg = msg
        now_ns = time.time_ns()
        # wall clocks: the frame's stamp is the bridge's (another host needs its clock synchronised, NTP/PTP)
        frame_age = (now_ns - msg.header.frame_ns) / 1e9 if msg.header.frame_ns else 0.0
        self.cycle.on_path(msg.to_path(), time.monotonic(), frame_age)
        self.rt.observe_latency("path_age", max(now_ns - msg.header.stamp_ns, 0) / 1e6)
        self.rt.observe_latency("frame_age", max(frame_age, 0.0) * 1e3)
        missing = [n for n, v in (("vehicle state", self.state), ("route", self.cruise)) if v is None]
        if missing:
            self.rt.set_stats(notes=[f"waiting for {', '.join(missing)}"])
            return
        t0 = time.perf_counter()
        self.cycle.plan(PathStatus(msg.status), msg.stop_s, self.state.to_ego(), self.cruise, self.dynamic,
                        self.static)
        self.rt.observe_latency("speed_plan", (time.perf_counter() - t0) * 1e3)
        self.rt.set_stats(notes=[])

    # -- control (worker thread, scheduled by the timer) ---------------------------------
    def tick(self) -> None:
        t0 = time.perf_counter()
        cycle = None if self.path_msg is None else self.path_msg.header.cycle
        ego = None if self.state is None else self.state.to_ego()
        cmd = self.cycle.command(ego, time.monotonic(), self.period)
        self.pub.put(CommandMsg(header=Header.for_cycle(cycle or 0), speed=cmd.speed, accel=cmd.accel,
                                steer=cmd.steer, stop=cmd.stop, reason=cmd.reason, path_cycle=cycle))
        self.rt.observe_latency("control", (time.perf_counter() - t0) * 1e3)


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(SERVICE, __doc__.splitlines()[0], TrackerConfig)
    parser.add_argument("--rate", type=positive, default=50.0, help="command rate [Hz] (default 50)")
    parser.add_argument("--stale-after", type=positive, default=STALE_AFTER,
                        help=f"command a stop when the newest path is older than this [s] (default {STALE_AFTER:g})")
    parser.add_argument("--max-frame-age", type=positive, default=MAX_FRAME_AGE,
                        help="command a stop once the perception frame the newest path was planned from is older "
                             f"than this [s] (default {MAX_FRAME_AGE:g}; the hosts' clocks must agree to well within it)")
    args = parser.parse_args(argv)

    def build(rt: ServiceRuntime, overrides: dict[str, object]) -> TrackerNode:
        v = rt.namespace
        node = TrackerNode(rt, rt.publisher(topics.command(v), CommandMsg), args.rate, args.stale_after, overrides,
                           args.max_frame_age)
        rt.subscribe_latest(topics.reference(v), ReferencePathMsg, node.on_reference)
        rt.subscribe_latest(topics.vehicle_state(v), VehicleStateMsg, node.on_state)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, node.on_obstacles)
        rt.subscribe_latest(topics.local_path(v), LocalPathMsg, node.on_path)
        return node

    return serve(SERVICE, parser, args, build, TrackerConfig,
                 on_start=lambda rt, node: start_timer(rt, node.period, node.tick, f"{SERVICE}-timer"))
