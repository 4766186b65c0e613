"""The `sim` backend of the vehicle bridge on Zenoh: the simulated car and world (`Drive`) on either clock.

`--clock sim` (`LockstepBridge`): the bridge owns simulated time and stamps every step with it. Before the
first step it sends the route and the car's state until every stage says it is ready; then each step's
VehicleState (and its frame) goes out and the world moves on once the tracker's command for that step — and
at a frame step every message of the frame's cycle — has come (services/vehicle_bridge/lockstep.py), so the
drive computes what `fcp sim` computes, at whatever pace the machine allows. A stage that does not answer
within `--guard` [s] of wall time ends the drive with an error naming it. Admin `clock` pauses and resumes.

`--clock wall` (`WallBridge`): real time × `--time-scale`, frozen at t = 0 until a command follows a path.

Either way the end writes the figure and the report, announces `scenario_end`, and keeps the car stopped.
"""

from __future__ import annotations

import argparse
import threading
import time

from common import topics
from common.messages import CommandMsg, CorridorMsg, FrenetObstaclesMsg, LocalPathMsg, PartitionMsg
from common.model import PathStatus
from common.plotting import plot_run
from common.strict_json import write
from common.transport import AdminRequest, ServiceRuntime, query_status
from services.vehicle_bridge.cycle import Cadence, RealTimeWorld
from services.vehicle_bridge.lockstep import Gate, Pacing, Resend, StepMsg, StepWait
from services.vehicle_bridge.outputs import SERVICE, BridgeOutputs
from services.vehicle_bridge.wall import WallRun
from simulation.drive import Drive
from simulation.world import ActuatorCommand

READY_POLL = 0.2  # [s] between two readiness rounds (route and state re-sent, stages asked) before a lockstep drive


def actuator(msg: CommandMsg) -> ActuatorCommand:
    return ActuatorCommand(accel=msg.accel, steer=msg.steer, speed_target=msg.speed)


class _Bridge:
    """What both clocks share: the drive, the outputs, the end."""

    clock = "sim"

    def __init__(self, rt: ServiceRuntime, drive: Drive, args: argparse.Namespace):
        self.rt, self.drive, self.args = rt, drive, args
        self.lock = threading.Lock()
        self.out = BridgeOutputs(rt, drive.scenario, drive.scenario.ego.vehicle)
        self.end_thread: threading.Thread | None = None
        self.error: str | None = None

    def end(self) -> None:
        """Score, plot, write the report (atomically, last: its existence means the run is done), announce."""
        drive, args = self.drive, self.args
        report = drive.report(self.clock, self.error)
        if args.plot is not None:
            plot_run(drive.frames, drive.trajectory, drive.scenario, drive.ref, f"{drive.scenario.name} — "
                     f"{drive.planner} (distributed): {'passed' if report.passed else 'FAILED'}", args.plot)
        if args.report is not None:
            write(args.report, report.model_dump())
        self.out.event("scenario_end", self.out.frame, passed=str(report.passed).lower(),
                       report="" if args.report is None else str(args.report), error=self.error or "")
        self.rt.set_stats(state="ended", notes=[f"scenario_end passed={report.passed}"
                                                + (f": {self.error}" if self.error else "")])
        print(f"scenario_end passed={report.passed}" + (f" error={self.error}" if self.error else ""), flush=True)

    def end_soon(self) -> None:
        self.end_thread = threading.Thread(target=self.end, name=f"{SERVICE}-end", daemon=True)
        self.end_thread.start()

    def wait_end(self) -> None:
        if self.end_thread is not None:  # a report half written is worse than a late exit
            self.end_thread.join(timeout=5.0)


class LockstepBridge(_Bridge):
    def __init__(self, rt: ServiceRuntime, drive: Drive, args: argparse.Namespace):
        super().__init__(rt, drive, args)
        self.changed = threading.Condition(self.lock)
        self.wait: StepWait | None = None
        self.gate = Gate(args.pause_at)
        self.pacing = Pacing(args.time_scale)
        self.route = Cadence(1.0, 0.0)  # re-sent every second of simulated time: the same messages every run
        self.resent = 0  # steps sent again
        v = rt.namespace
        inputs: tuple[tuple[str, type[StepMsg]], ...] = (
            (topics.command(v), CommandMsg), (topics.local_path(v), LocalPathMsg), (topics.corridor(v), CorridorMsg),
            (topics.partition(v), PartitionMsg), (topics.frenet_obstacles(v), FrenetObstaclesMsg))
        for key, model in inputs:
            rt.subscribe_queue(key, model, self.offer, maxlen=256)
        rt.add_admin("clock", self.on_clock)
        rt.set_stats(state="waiting", notes=["waiting for the stages to be ready"], ready=True)

    def offer(self, msg: StepMsg) -> None:
        with self.lock:
            if self.wait is not None and self.wait.offer(msg):
                self.changed.notify_all()

    def on_clock(self, req: AdminRequest) -> dict[str, object]:
        """`pause=T` (pause at the first frame step at or after T [s]), `resume` (with `pause=T`: the next one
        too); answers the clock's state."""
        params = req.parameters
        with self.lock:
            pause = float(params["pause"]) if "pause" in params else None
            if "resume" in params:
                self.gate.resume(pause)
                self.pacing.rebase()
                self.changed.notify_all()
            elif pause is not None:
                self.gate.pause(pause)
            return {"clock": self.clock, "t": self.drive.t, "step": self.drive.steps, "frame": self.drive.next_frame,
                    "resent": self.resent,
                    "paused": self.gate.paused_at is not None, "pause_at": self.gate.pause_at,
                    "finished": self.drive.finished or self.error is not None}

    def loop(self, stop: threading.Event) -> None:
        self.out.serve_route()
        if self.ready(stop):
            self.rt.set_stats(state="running", notes=[])
            while not stop.is_set() and not self.drive.finished and self.error is None:
                self.step(stop)
        if not stop.is_set():
            self.end_soon()

    def ready(self, stop: threading.Event) -> bool:
        """Send the route and the car's state until every stage the drive waits for is ready (`--guard`)."""
        need, deadline = set(self.args.lockstep_stages), time.monotonic() + self.args.guard
        ego = self.drive.world.ego_state()
        while not stop.is_set():
            self.out.route()
            self.out.preroll(ego)
            ready = {d.service for d in query_status(self.rt.session, self.rt.namespace, timeout=READY_POLL,
                                                     run_id=self.rt.run_id) if d.ready}
            if need <= ready:
                return True
            if time.monotonic() > deadline:
                self.error = (f"{', '.join(sorted(need - ready))} not ready within {self.args.guard:g} s "
                              "(--guard): no route, no vehicle params or no active governor")
                return False
        return False

    def step(self, stop: threading.Event) -> None:
        drive = self.drive
        with self.lock:  # a swap holds the clock here, between two cycles
            while self.gate.reached(drive.t, drive.frame_due) and not stop.is_set():
                self.changed.wait(0.1)
        time.sleep(self.pacing.delay(drive.t, time.monotonic()))
        step = drive.observe()
        with self.lock:
            self.wait = wait = StepWait(step.index, step.t, None if step.frame is None else step.frame.id)
        if self.route.due(step.t):
            self.out.route()
        sent_ns = self.out.step(step)
        start = time.monotonic()
        resend = Resend(start)
        while True:
            with self.lock:
                if wait.missing() is not None and not stop.is_set():
                    self.changed.wait(0.05)
                missing = wait.missing()
            now = time.monotonic()
            if missing is None or stop.is_set():
                break
            if now - start > self.args.guard:
                frame = "" if step.frame is None else f", frame {step.frame.id}"
                self.error = (f"{missing} did not answer step {step.index} (t = {step.t:.2f} s{frame}) within "
                              f"{self.args.guard:g} s (--guard)")
                return
            if resend.due(now):  # lost on the way? the stages answer a repeat with what they sent for it
                self.rt.log.info("step %d (t = %.2f s) sent again after %.1f s: waiting for %s", step.index, step.t,
                                 now - start, missing)
                self.resent += 1
                self.out.step(step)
        with self.lock:
            self.wait = None
        if missing is not None:
            return
        if step.frame is not None and sent_ns is not None:
            latency = max(time.time_ns() - sent_ns, 0) / 1e6
            drive.planned(wait.planned(latency))
            self.rt.observe_latency("objects_to_path", latency)
        assert wait.command is not None
        drive.advance(actuator(wait.command))


class WallBridge(_Bridge):
    clock = "wall"

    def __init__(self, rt: ServiceRuntime, drive: Drive, args: argparse.Namespace):
        super().__init__(rt, drive, args)
        self.run = WallRun(drive)
        self.world = RealTimeWorld(self.run, args.time_scale or 1.0, args.start_timeout, time.monotonic())
        self.partitions: dict[tuple[int, str, int], PartitionMsg] = {}
        v = rt.namespace
        rt.subscribe_latest(topics.command(v), CommandMsg, self.on_command)
        rt.subscribe_queue(topics.local_path(v), LocalPathMsg, self.on_path, maxlen=64)  # every cycle counts
        rt.subscribe_queue(topics.partition(v), PartitionMsg, self.on_partition, maxlen=64)
        rt.subscribe_latest(topics.corridor(v), CorridorMsg, self.on_corridor)
        rt.subscribe_latest(topics.frenet_obstacles(v), FrenetObstaclesMsg, self.on_scene)
        rt.set_stats(state="waiting", notes=["frozen at t=0 until a command that follows a path"], ready=True)

    def on_command(self, msg: CommandMsg) -> None:
        with self.lock:
            started = self.world.command(actuator(msg), follows_path=msg.path_cycle is not None)
        if started:
            self.rt.set_stats(state="running", notes=[])

    def on_partition(self, msg: PartitionMsg) -> None:
        with self.lock:
            self.partitions[(msg.header.cycle, msg.governor, msg.epoch)] = msg
            while len(self.partitions) > 64:
                self.partitions.pop(next(iter(self.partitions)))

    def on_path(self, msg: LocalPathMsg) -> None:
        with self.lock:
            part = self.partitions.get((msg.header.cycle, msg.governor, msg.epoch))
            ms = self.run.observe_path(msg.header.cycle, PathStatus(msg.status), msg.to_path(),
                                       None if part is None else part.to_partition(), time.time_ns())
        if ms is not None:
            self.rt.observe_latency("objects_to_path", ms)

    def on_corridor(self, msg: CorridorMsg) -> None:
        with self.lock:
            self.run.seen.corridor = msg.to_corridor()

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        with self.lock:
            self.run.seen.scene = msg.to_scene()

    def loop(self, stop: threading.Event) -> None:
        """The steps due, published outside the lock; the end's outputs on a thread of their own."""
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
                    self.end_soon()
            stop.wait(max(self.world.next_wake() - time.monotonic(), 0.001))
