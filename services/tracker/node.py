"""Tracker node: LocalPath → speed profile → Command, on either clock: a command per `--rate` timer tick from the
latest state (wall clock), or one per step's state once its frame's path is in (sim clock, `LockstepJoin`); both
by services/tracker/cycle.py's `TrackerCycle`, which also commands the stop for a missing, stale or old path."""

from __future__ import annotations

import time

from common import topics
from common.messages import CommandMsg, FrenetObstaclesMsg, Header, LocalPathMsg, ReferencePathMsg, VehicleStateMsg
from common.model import EgoState, FrenetScene, PathStatus
from common.transport import ServiceRuntime, TypedPublisher
from nodekit.flags import with_overrides
from nodekit.inputs import Answering, Waiting
from nodekit.serving import serve
from nodekit.threads import start_timer
from services.tracker import flags
from services.tracker.config import TrackerConfig
from services.tracker.cycle import LockstepJoin, TrackerCycle, stale_limit

SERVICE = "tracker"


class TrackerNode:
    """Latest inputs into the `TrackerCycle`, and its command on each control tick or lockstep step."""

    def __init__(self, rt: ServiceRuntime, pub: TypedPublisher[CommandMsg], rate_hz: float, stale_after: float,
                 max_frame_age: float, overrides: dict[str, object]):
        self.rt, self.overrides = rt, overrides
        self.pub = Answering(pub, key=lambda m: m.step)
        self.period, self.stale_after = 1.0 / rate_hz, stale_after
        self.cycle = TrackerCycle(stale_after, max_frame_age)
        self.route: ReferencePathMsg | None = None
        self.state: VehicleStateMsg | None = None
        self.scene: FrenetScene | None = None  # the newest (wall clock): its obstacles for the profile and stops
        self.path_msg: LocalPathMsg | None = None
        self.join: LockstepJoin[VehicleStateMsg, LocalPathMsg, FrenetScene] = LockstepJoin()
        self.waiting = Waiting(rt)

    # -- inputs (worker thread) ---------------------------------------------------------
    def on_reference(self, msg: ReferencePathMsg) -> None:
        self.route = msg
        self.waiting.check(vehicle_params=self.cycle.vehicle, route=self.route)

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.cycle.vehicle is None:  # vehicle params never change within a run
            vehicle = msg.vehicle.to_vehicle()
            self.rt.config = cfg = with_overrides(TrackerConfig.for_vehicle(vehicle), self.overrides)
            self.cycle.configure(vehicle, cfg)
            self.waiting.check(vehicle_params=self.cycle.vehicle, route=self.route)
        self.state = msg
        if msg.step is not None and not self.pub.again(msg.step):  # a lockstep resend: the step's command again
            self.join.state(msg, msg.frame)
            self.answer()

    def on_obstacles(self, msg: FrenetObstaclesMsg) -> None:
        if msg.header.lockstep:
            self.join.scene(msg.header.cycle, msg.to_scene())
            self.answer()
        else:
            self.scene = msg.to_scene()

    def on_path(self, msg: LocalPathMsg) -> None:
        if msg.header.lockstep:
            self.join.path(msg.header.cycle, msg)
            return self.answer()
        now_ns = time.time_ns()
        # wall clocks: the frame's stamp is the bridge's (another host needs its clock synchronised, NTP/PTP)
        frame_age = (now_ns - msg.header.frame_ns) / 1e9 if msg.header.frame_ns else 0.0
        self.rt.observe_latency("path_age", max(now_ns - msg.header.stamp_ns, 0) / 1e6)
        self.rt.observe_latency("frame_age", max(frame_age, 0.0) * 1e3)
        if self.state is not None and self.route is not None:
            self.follow(msg, self.state, time.monotonic(), frame_age, self.scene)

    def follow(self, msg: LocalPathMsg, state: VehicleStateMsg, now: float, frame_age: float,
               scene: FrenetScene | None) -> None:
        """The new path and its speed profile, from the ego's place on it."""
        assert self.route is not None
        self.path_msg = msg
        self.cycle.on_path(msg.to_path(), now, frame_age)
        t0 = time.perf_counter()
        self.cycle.plan(PathStatus(msg.status), msg.stop_s, state.to_ego(), self.route.cruise_speed,
                        () if scene is None else scene.dynamic, () if scene is None else scene.static, state.pace)
        self.rt.observe_latency("speed_plan", (time.perf_counter() - t0) * 1e3)

    # -- control (worker thread) ----------------------------------------------------------
    def answer(self) -> None:
        """Sim clock: the pending step's command once its inputs are in, at the state's simulated time."""
        got = self.join.ready() if self.route is not None else None
        if got is None:
            return
        state, inputs = got
        if inputs is not None:
            path, scene = inputs
            assert self.route is not None and path.header.sim_time is not None
            if self.route.frame_period is not None:  # a path every frame is never stale, at any frame rate
                self.cycle.stale_after = stale_limit(self.route.frame_period, self.stale_after)
            self.follow(path, state, path.header.sim_time, 0.0, scene)
        self.command(state.to_ego(), state.stamp, Header.for_cycle(0, sim_time=state.header.sim_time), state.step)

    def tick(self) -> None:
        """Wall clock: the timer's command (none under the sim clock: each step is answered by `answer`)."""
        if self.state is None or self.state.step is None:
            self.command(None if self.state is None else self.state.to_ego(), time.monotonic(), Header.for_cycle(0))

    def command(self, ego: EgoState | None, now: float, header: Header, step: int | None = None) -> None:
        t0 = time.perf_counter()
        cycle = None if self.path_msg is None else self.path_msg.header.cycle
        cmd = self.cycle.command(ego, now, self.period)
        self.pub.put(CommandMsg(header=header.model_copy(update={"cycle": cycle or 0}), speed=cmd.speed,
                                accel=cmd.accel, steer=cmd.steer, stop=cmd.stop, reason=cmd.reason, path_cycle=cycle,
                                step=step))
        self.rt.observe_latency("control", (time.perf_counter() - t0) * 1e3)


def main(argv: list[str] | None = None) -> int:
    parser = flags.parser(SERVICE, "Tracker node: LocalPath → speed profile → Command, on either clock.")
    args = parser.parse_args(argv)

    def build(rt: ServiceRuntime, overrides: dict[str, object]) -> TrackerNode:
        v = rt.namespace
        node = TrackerNode(rt, rt.publisher(topics.command(v), CommandMsg), args.rate, args.stale_after,
                           args.max_frame_age, overrides)
        # the newest of each: under the sim clock one step (one state, one frame's path) is in flight at a time
        rt.subscribe_latest(topics.reference(v), ReferencePathMsg, node.on_reference)
        rt.subscribe_latest(topics.vehicle_state(v), VehicleStateMsg, node.on_state)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, node.on_obstacles)
        rt.subscribe_latest(topics.local_path(v), LocalPathMsg, node.on_path)
        return node

    return serve(SERVICE, parser, args, build, TrackerConfig,
                 on_start=lambda rt, node: start_timer(rt, node.period, node.tick, f"{SERVICE}-timer"))
