"""The fault schedule of `fcp chaos` (DESIGN §4, §7): faults injected into a supervised distributed
run, measured from a separate Zenoh observer session, and the figures of the chaos report.

Faults, one at a time, each after the previous one has recovered (the throttle right after the first kill):
- `kill`: SIGKILL of one service (every pipeline service, then the recorder); the supervisor restarts it.
  The vehicle bridge goes first: its simulated world dies with it, so the restarted bridge runs the
  whole scenario again — the one the collision verdict is about — while the other faults are injected.
- `garbage`: a burst of malformed payloads on every fcp key.
- `dropout`: perception stalls (the perception_proc process is stopped, SIGSTOP, then resumed, SIGCONT).
- `throttle`: the Path Optimizer held to a small share of the CPU for a while (stopped and resumed in a duty
  cycle, SIGSTOP/SIGCONT, as `cpulimit` does): its cycles overrun their deadline, paths come late or go stale.

Figures, from the observer's timelines (wall clock, ns):
- stale-path event: the newest local path (for the tracker: the newest command) gets older than the
  tracker's stale limit; `stop_latency_ms` = its age when the car is first told to stop (a Command
  with `stop`) or brakes (a VehicleState at ≥ `brake_fraction` of max_decel, or already at rest).
- `recovery_s`: from the restarted service's liveliness token (the resume, for a dropout; the end of a
  burst) until its output is at full rate again: local paths for `full_rate_cycles` consecutive
  perception frames (commands at the tracker's rate, for the tracker; the first message in the new
  file, for the recorder).
- `band_rests`: times the car stood inside the band of a moving vehicle that then passed it (the bridge's last
  run, its world replayed without the ego: `bench.rests.car_passing_at_rest`).
- `recorder_lost`: messages published (per publisher, from the header seq counters and each last
  instance's final `published` counter) that are in no recorded file, outside the killed windows.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from common import topics
from common.codec import ENCODING, DecodeError, decode
from common.messages import CommandMsg, DiagnosticsMsg, LocalPathMsg, ObjectListMsg, VehicleStateMsg, message_for_key
from common.transport import ZenohSettings, open_session, query_admin

STALE_REASONS = ("stale path", "no path")
KILL_ORDER = ("vehicle_bridge", "perception_proc", "decision", "bounds", "optimizer", "tracker", "recorder")


class ChaosConfig(BaseModel):
    """The fault schedule and the limits the report is judged by."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kill_order: tuple[str, ...] = Field(KILL_ORDER, description="services SIGKILLed, one at a time, in this order")
    warmup: float = Field(2.0, gt=0, description="full-rate paths this long before the first fault [s]")
    settle: float = Field(1.5, ge=0, description="pause after a recovery before the next fault [s]")
    garbage_per_key: int = Field(200, ge=1, description="malformed payloads per fcp key in the burst [-]")
    dropout: float = Field(1.0, gt=0, description="length of the perception dropout [s]")
    throttle: float = Field(4.0, gt=0, description="how long the optimizer is held to `throttle_share` of the CPU [s]")
    throttle_share: float = Field(0.03, gt=0, lt=1, description="the share of the CPU the throttled optimizer gets [-]")
    throttle_period: float = Field(0.05, gt=0, description="period of the throttle's stop/resume duty cycle [s]")
    stale_after: float = Field(0.25, gt=0, description="the tracker's and bridge's staleness limit [s]")
    stop_limit_ms: float = Field(300.0, gt=0, description="a stale-path event must end in a stop within this [ms]")
    recovery_limit_s: float = Field(1.0, gt=0, description="full rate must return within this of a restart [s]")
    full_rate_cycles: int = Field(5, ge=2, description="consecutive cycles with a path that count as full rate [-]")
    rate_slack: float = Field(1.6, gt=1, description="an arrival gap up to this × the nominal period is full rate [-]")
    brake_fraction: float = Field(0.9, gt=0, le=1, description="braking: accel ≤ −this × max_decel [-]")
    at_rest: float = Field(0.05, ge=0, description="a speed below this is a stopped car [m/s]")
    recovery_timeout: float = Field(30.0, gt=0, description="give up waiting for a recovery after this [s]")

    def scaled(self, k: float) -> ChaosConfig:
        """A copy for a car k times the full-size one: only the at-rest speed scales."""
        return self.model_copy(update={"at_rest": self.at_rest * k})


# -- timelines ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CommandEvent:
    t_ns: int
    stop: bool
    reason: str
    path_cycle: int | None


@dataclass(frozen=True)
class StateEvent:
    t_ns: int
    speed: float
    accel: float
    x: float = 0.0  # [m]
    y: float = 0.0  # [m]
    stamp: float = 0.0  # the bridge's world time [s]


@dataclass(frozen=True)
class AliveEvent:
    t_ns: int
    service: str
    instance: str
    up: bool


@dataclass
class Timelines:
    """What the observer saw, by arrival time (time.time_ns())."""

    paths: list[tuple[int, int]] = field(default_factory=list)  # (t_ns, cycle)
    frames: list[tuple[int, int]] = field(default_factory=list)
    commands: list[CommandEvent] = field(default_factory=list)
    states: list[StateEvent] = field(default_factory=list)
    alive: list[AliveEvent] = field(default_factory=list)
    max_decel: float | None = None


class Observer:
    """A Zenoh session of its own that records the paths, commands, states, liveliness and diagnostics."""

    def __init__(self, settings: ZenohSettings):
        self.settings = settings
        self.v = settings.namespace
        self.session = open_session(settings)
        self.lock = threading.Lock()
        self.tl = Timelines()
        self.diags: dict[tuple[str, str], DiagnosticsMsg] = {}  # newest per (service, instance)
        v = self.v
        self._entities = [
            self.session.declare_subscriber(topics.local_path(v), self._typed(LocalPathMsg, self._on_path)),
            self.session.declare_subscriber(topics.objects(v), self._typed(ObjectListMsg, self._on_frame)),
            self.session.declare_subscriber(topics.command(v), self._typed(CommandMsg, self._on_command)),
            self.session.declare_subscriber(topics.vehicle_state(v), self._typed(VehicleStateMsg, self._on_state)),
            self.session.declare_subscriber(topics.diag_all(v), self._typed(DiagnosticsMsg, self._on_diag)),
            self.session.liveliness().declare_subscriber(topics.alive_all(v), self._on_alive, history=True),
        ]

    def _typed(self, model, fn):
        def on_sample(sample: zenoh.Sample) -> None:
            t = time.time_ns()
            try:
                msg = decode(sample.payload.to_bytes(), model)
            except DecodeError:
                return  # the garbage burst, or the fuzz: not the services' output
            with self.lock:
                fn(t, msg)

        return on_sample

    def _on_path(self, t: int, m: LocalPathMsg) -> None:
        self.tl.paths.append((t, m.header.cycle))

    def _on_frame(self, t: int, m: ObjectListMsg) -> None:
        self.tl.frames.append((t, m.header.cycle))

    def _on_command(self, t: int, m: CommandMsg) -> None:
        self.tl.commands.append(CommandEvent(t, m.stop, m.reason, m.path_cycle))

    def _on_state(self, t: int, m: VehicleStateMsg) -> None:
        self.tl.max_decel = m.vehicle.max_decel
        self.tl.states.append(StateEvent(t, m.speed, m.accel, m.x, m.y, m.stamp))

    def _on_diag(self, t: int, m: DiagnosticsMsg) -> None:
        old = self.diags.get((m.service, m.instance))
        if old is None or m.header.stamp_ns >= old.header.stamp_ns:
            self.diags[(m.service, m.instance)] = m

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            a = topics.parse_alive(str(sample.key_expr))
        except ValueError:
            return
        with self.lock:
            self.tl.alive.append(AliveEvent(time.time_ns(), a.service, a.instance,
                                            sample.kind == zenoh.SampleKind.PUT))

    # -- queries -------------------------------------------------------------------------
    def snapshot(self) -> Timelines:
        with self.lock:
            tl = self.tl
            return Timelines(list(tl.paths), list(tl.frames), list(tl.commands), list(tl.states), list(tl.alive),
                             tl.max_decel)

    def up_since(self, service: str, t_ns: int, not_instance: str | None = None) -> AliveEvent | None:
        """The first liveliness token of `service` declared after `t_ns` (by another instance)."""
        with self.lock:
            for a in self.tl.alive:
                if a.up and a.service == service and a.t_ns >= t_ns and a.instance != not_instance:
                    return a
        return None

    def instance_of(self, service: str) -> str | None:
        """The instance of `service` whose token is up now."""
        live: dict[str, bool] = {}
        with self.lock:
            for a in self.tl.alive:
                if a.service == service:
                    live[a.instance] = a.up
        up = [i for i, u in live.items() if u]
        return up[-1] if up else None

    def rejected(self) -> dict[str, int]:
        """Rejected payloads per service, summed over its live instances' newest diagnostics."""
        out: dict[str, int] = {}
        with self.lock:
            for (svc, _), d in self.diags.items():
                out[svc] = out.get(svc, 0) + d.rejected
        return out

    def closing(self, names: Sequence[str], timeout: float) -> dict[str, DiagnosticsMsg]:
        """The final (state "closing") diagnostics of the newest instance of each of `names`."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                done = {s: d for (s, _), d in self.diags.items() if s in names and d.state == "closing"}
            if len(done) == len(names) or time.monotonic() > deadline:
                return done
            time.sleep(0.02)

    def put_raw(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, encoding=zenoh.Encoding(ENCODING))

    def recorded_total(self, timeout: float = 0.5) -> int | None:
        """Messages the live recorder has recorded (its admin `recorded`), None without an answer."""
        for reply in query_admin(self.session, topics.admin(self.v, "recorder", "recorded"), timeout=timeout):
            if reply.ok is not None:
                try:
                    return sum(json.loads(reply.ok.payload.to_bytes())["recorded"].values())
                except (ValueError, KeyError, TypeError):
                    continue
        return None

    def close(self) -> None:
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001, S110 — closing: an entity of a lost session
                pass
        self.session.close()


# -- the figures (pure) ------------------------------------------------------------------
def _after(times: Sequence[int], t: int) -> int:
    return int(np.searchsorted(np.asarray(times, dtype=np.int64), t, side="left"))


def full_rate_since(arrivals: Sequence[int], t0_ns: int, period_s: float, run: int, slack: float) -> int | None:
    """Arrival time of the first of `run` consecutive arrivals after `t0_ns` whose gaps are each at
    most `slack` × `period_s`; None if the rate never returned."""
    t = np.asarray(arrivals, dtype=np.int64)
    i = _after(arrivals, t0_ns)
    gap_max = slack * period_s * 1e9
    ok = np.diff(t[i:]) <= gap_max
    need = run - 1
    streak = 0
    for j, good in enumerate(ok):
        streak = streak + 1 if good else 0
        if streak >= need:
            return int(t[i + j - need + 1])
    return None


def stop_latency_ms(fresh: Sequence[int], t_fault_ns: int, commands: Sequence[CommandEvent],
                    states: Sequence[StateEvent], stale_after: float, max_decel: float | None,
                    brake_fraction: float = 0.9, at_rest: float = 0.05, grace_ns: int = 50_000_000
                    ) -> tuple[bool, float | None]:
    """(stale event?, latency [ms]) of a fault at `t_fault_ns` for the `fresh` arrivals (paths, or the
    tracker's commands) the car follows: the newest before the fault ages past `stale_after` before the
    next arrives → a stale event, whose latency is that arrival's age when the car is first told to stop or
    brakes (None: it never did)."""
    # a message in flight at the fault still arrives within ms
    i = int(np.searchsorted(np.asarray(fresh, dtype=np.int64), t_fault_ns + grace_ns, side="right"))
    if i == 0:
        return False, None
    t_last = fresh[i - 1]
    t_next = fresh[i] if i < len(fresh) else None
    if t_next is not None and t_next - t_last <= stale_after * 1e9:
        return False, None
    candidates = [c.t_ns for c in commands if c.t_ns > t_last and c.stop]
    brake = -brake_fraction * max_decel if max_decel else -np.inf
    candidates += [s.t_ns for s in states if s.t_ns > t_last and (s.accel <= brake or abs(s.speed) <= at_rest)]
    if not candidates:
        return True, None
    return True, (min(candidates) - t_last) / 1e6


@dataclass(frozen=True)
class StreamMessage:
    """One recorded data-channel message, identified by its publisher's counters."""

    key: str
    source: str
    seq: int
    stamp_ns: int


@dataclass(frozen=True)
class Loss:
    lost: int  # published, not recorded, outside every excused window
    excused: int  # not recorded, inside a killed window
    by_key: dict[str, int]


def recorder_loss(recorded: Iterable[StreamMessage], windows: Sequence[tuple[int, int]],
                  final_published: dict[str, int]) -> Loss:
    """Messages published but not recorded. Each publisher instance numbers its messages per key
    0, 1, 2, … (header seq), so a gap in a recorded stream is a loss; a restarted instance starts
    again at 0 with newer stamps. A gap whose time span meets a killed window [t0, t1] (ns) is
    excused. The last instance of each service must also have had all of its final `published`
    counter recorded (what it sent after its last recorded message)."""
    streams: dict[tuple[str, str], list[StreamMessage]] = {}
    for m in recorded:
        streams.setdefault((m.key, m.source), []).append(m)

    def excused(t0: int, t1: int) -> bool:
        return any(t0 <= w1 and w0 <= t1 for w0, w1 in windows)

    lost = exc = 0
    by_key: dict[str, int] = {}
    last_count: dict[str, int] = {}
    for (key, source), msgs in streams.items():
        msgs.sort(key=lambda m: m.stamp_ns)
        segments: list[list[StreamMessage]] = [[]]
        for m in msgs:
            if segments[-1] and m.seq <= segments[-1][-1].seq:
                if m.seq == segments[-1][-1].seq:
                    continue  # a duplicate delivery (the old and the new file overlapping)
                segments.append([])
            segments[-1].append(m)
        for seg in segments:
            prev_seq, prev_t = -1, seg[0].stamp_ns  # seq 0 is due at the instance's first message
            for m in seg:
                missing = m.seq - prev_seq - 1
                if missing > 0:
                    if excused(prev_t, m.stamp_ns):
                        exc += missing
                    else:
                        lost += missing
                        by_key[key] = by_key.get(key, 0) + missing
                prev_seq, prev_t = m.seq, m.stamp_ns
        last_count[source] = last_count.get(source, 0) + segments[-1][-1].seq + 1
    for source, published in final_published.items():
        tail = published - last_count.get(source, 0)
        if tail > 0:
            lost += tail
            by_key[f"(after the last recorded message of {source})"] = tail
    return Loss(lost=lost, excused=exc, by_key=by_key)


def stream_messages(messages: Iterable) -> list[StreamMessage]:
    """The data-channel and event messages of recorded logs (`LogMessage`s), Diagnostics excluded
    (their publishers are not counted in `published`)."""
    out = []
    for m in messages:
        model = message_for_key(m.topic)
        if model is None or model is DiagnosticsMsg:
            continue
        try:
            h = msgpack.unpackb(m.data, raw=False)["header"]
            out.append(StreamMessage(m.topic, str(h["source"]), int(h["seq"]), int(h["stamp_ns"])))
        except Exception:  # noqa: BLE001, S112 — a payload the recorder kept on its rejected channel
            continue
    return out


# -- the schedule ------------------------------------------------------------------------
@dataclass
class Fault:
    """One injected fault and what it caused (the report's `faults` entry, with extras)."""

    kind: str  # kill, garbage, dropout, throttle
    target: str  # a service, or "all keys"
    t: float  # [s] after the run's start
    stop_latency_ms: float | None = None
    recovery_s: float | None = None
    stale_event: bool = False
    restart_s: float | None = None  # kill → the new instance's liveliness token [s]
    pid: int | None = None
    new_pid: int | None = None
    detail: dict[str, object] = field(default_factory=dict)
    t_ns: int = 0
    t_back_ns: int | None = None  # restarted / resumed / burst over
    t_recovered_ns: int | None = None

    def to_json(self) -> dict[str, object]:
        d = asdict(self)
        for k in ("t_ns", "t_back_ns", "t_recovered_ns"):
            d.pop(k)
        return d


def garbage_payloads(n: int, rng: np.random.Generator) -> list[bytes]:
    """Malformed payloads: random bytes, msgpack of the wrong types, maps missing fields, NaN."""
    shapes: list[Callable[[int], bytes]] = [
        lambda i: rng.bytes(int(rng.integers(0, 256))),
        lambda i: msgpack.packb(int(i)),
        lambda i: msgpack.packb(["header", float("nan"), i]),
        lambda i: msgpack.packb({"header": {"stamp_ns": -1, "seq": "x"}, "x": float("inf")}),
        lambda i: msgpack.packb({"header": {"stamp_ns": 0, "seq": i, "source": "chaos", "cycle": 0}}),
    ]
    return [shapes[i % len(shapes)](i) for i in range(n)]


class ChaosRun:
    """Injects the schedule into a running `Supervisor` and measures it with an `Observer`."""

    def __init__(self, sup, observer: Observer, config: ChaosConfig, frame_period: float,
                 command_period: float = 0.02, progress: Callable[[str], None] | None = None):
        self.sup, self.obs, self.config = sup, observer, config
        self.frame_period, self.command_period = frame_period, command_period
        self.faults: list[Fault] = []
        self.t0_ns = time.time_ns()
        self.progress = progress or (lambda _: None)

    def _paths(self) -> list[int]:
        return [t for t, _ in self.obs.snapshot().paths]

    def _full_rate(self, t0_ns: int, timeout: float, what: str = "paths") -> int | None:
        c = self.config
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            tl = self.obs.snapshot()
            if what == "commands":
                times = [e.t_ns for e in tl.commands if e.path_cycle is not None and e.reason not in STALE_REASONS]
                period, run = self.command_period, c.full_rate_cycles * max(1, round(self.frame_period
                                                                                     / self.command_period))
            else:
                times, period, run = [t for t, _ in tl.paths], self.frame_period, c.full_rate_cycles
            t = full_rate_since(times, t0_ns, period, run, c.rate_slack)
            if t is not None:
                return t
            time.sleep(0.05)
        return None

    def warm_up(self, timeout: float = 60.0) -> bool:
        """Wait until paths flow at full rate, then `warmup` seconds more."""
        if self._full_rate(time.time_ns() - int(60e9), timeout) is None:
            return False
        time.sleep(self.config.warmup)
        self.t0_ns = time.time_ns()
        return True

    def _new_fault(self, kind: str, target: str) -> Fault:
        now = time.time_ns()
        f = Fault(kind=kind, target=target, t=round((now - self.t0_ns) / 1e9, 3), t_ns=now)
        self.faults.append(f)
        self.progress(f"{kind} {target} at t={f.t:.1f} s")
        return f

    def kill(self, name: str) -> Fault:
        old_instance = self.obs.instance_of(name)
        pid = self.sup.pids()[name]
        f = self._new_fault("kill", name)
        f.pid = pid
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + self.config.recovery_timeout
        up = None
        while up is None and time.monotonic() < deadline:
            up = self.obs.up_since(name, f.t_ns, not_instance=old_instance)
            time.sleep(0.01)
        if up is None:
            f.detail["error"] = "not restarted"
            return f
        f.t_back_ns = up.t_ns
        f.restart_s = round((up.t_ns - f.t_ns) / 1e9, 3)
        f.new_pid = self.sup.pids().get(name)
        if name == "recorder":
            self._recorder_back(f)
        else:
            self._recover(f, "commands" if name == "tracker" else "paths")
        return f

    def _recorder_back(self, f: Fault) -> None:
        deadline = time.monotonic() + self.config.recovery_timeout
        while time.monotonic() < deadline:
            n = self.obs.recorded_total(timeout=0.3)
            if n:
                f.t_recovered_ns = time.time_ns()
                f.recovery_s = round((f.t_recovered_ns - f.t_back_ns) / 1e9, 3)
                return
            time.sleep(0.02)

    def _recover(self, f: Fault, what: str) -> None:
        t = self._full_rate(f.t_back_ns, self.config.recovery_timeout, what)
        if t is not None:
            f.t_recovered_ns = t
            f.recovery_s = round(max(t - f.t_back_ns, 0) / 1e9, 3)

    def garbage(self, keys: Sequence[str], seed: int = 0) -> Fault:
        before = self.obs.rejected()
        f = self._new_fault("garbage", "all keys")
        payloads = garbage_payloads(self.config.garbage_per_key, np.random.default_rng(seed))
        for p in payloads:
            for k in keys:
                self.obs.put_raw(k, p)
        f.t_back_ns = time.time_ns()
        f.detail["payloads"] = len(payloads) * len(keys)
        f.detail["keys"] = len(keys)
        self._recover(f, "paths")
        time.sleep(1.2)  # the next 1 Hz diagnostics carry the counts
        after = self.obs.rejected()
        f.detail["rejected"] = {s: after.get(s, 0) - before.get(s, 0) for s in after}
        return f

    def dropout(self, name: str = "perception_proc") -> Fault:
        pid = self.sup.pids()[name]
        f = self._new_fault("dropout", name)
        f.pid = pid
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(self.config.dropout)
        finally:
            os.kill(pid, signal.SIGCONT)
        f.t_back_ns = time.time_ns()
        f.detail["duration_s"] = self.config.dropout
        self._recover(f, "paths")
        return f

    def throttle(self, name: str = "optimizer") -> Fault:
        """`name` held to `throttle_share` of the CPU for `throttle` seconds: resumed for share × period, stopped
        for the rest of each `throttle_period`."""
        c = self.config
        pid = self.sup.pids()[name]
        f = self._new_fault("throttle", name)
        f.pid = pid
        paths_before = len(self._paths())
        end = time.monotonic() + c.throttle
        try:
            while time.monotonic() < end:
                time.sleep(c.throttle_share * c.throttle_period)
                os.kill(pid, signal.SIGSTOP)
                time.sleep((1.0 - c.throttle_share) * c.throttle_period)
                os.kill(pid, signal.SIGCONT)
        finally:
            os.kill(pid, signal.SIGCONT)
        f.t_back_ns = time.time_ns()
        f.detail.update(duration_s=c.throttle, cpu_share=c.throttle_share, paths=len(self._paths()) - paths_before,
                        frames_due=round(c.throttle / self.frame_period))
        self._recover(f, "paths")
        return f

    def run(self, garbage_keys: Sequence[str]) -> list[Fault]:
        """The whole schedule: every kill, the throttle after the first (the restarted bridge's drive is young
        then: the throttle falls on its way past the parked cars, not after its goal), the burst, the dropout;
        each after the previous recovered."""
        for i, name in enumerate(self.config.kill_order):
            self.kill(name)
            time.sleep(self.config.settle)
            if i == 0:
                self.throttle()
                time.sleep(self.config.settle)
        self.garbage(garbage_keys)
        time.sleep(self.config.settle)
        self.dropout()
        time.sleep(self.config.settle)
        return self.faults

    def measure(self) -> None:
        """Stale-path events and their stop latencies, from the timelines (after the run)."""
        c = self.config
        tl = self.obs.snapshot()
        paths = [t for t, _ in tl.paths]
        commands = [e.t_ns for e in tl.commands]
        for f in self.faults:
            if f.kind == "kill" and f.target == "vehicle_bridge":
                f.detail["note"] = "the simulated car stops with its bridge; the restarted bridge runs the scenario anew"
                continue
            fresh = commands if f.target == "tracker" and f.kind == "kill" else paths
            f.stale_event, f.stop_latency_ms = stop_latency_ms(
                fresh, f.t_ns, tl.commands, tl.states, c.stale_after, tl.max_decel, c.brake_fraction, c.at_rest)
            if f.stop_latency_ms is not None:
                f.stop_latency_ms = round(f.stop_latency_ms, 1)

    def killed_windows(self, flush_period: float) -> list[tuple[int, int]]:
        """`excused_windows` of this run's faults."""
        return excused_windows(self.faults, flush_period)


def last_run(states: Sequence[StateEvent]) -> list[StateEvent]:
    """The states of the bridge's last run: from the last time its world's clock went back (a restarted bridge
    runs the scenario anew)."""
    start = 0
    for i in range(1, len(states)):
        if states[i].stamp < states[i - 1].stamp:
            start = i
    return list(states[start:])


def rest_spells(states: Sequence[StateEvent], at_rest: float) -> list[list[StateEvent]]:
    """The runs of consecutive states below `at_rest` [m/s]."""
    spells: list[list[StateEvent]] = []
    for prev, s in zip([None, *states[:-1]], states):
        if s.speed < at_rest:
            if prev is None or prev.speed >= at_rest:
                spells.append([])
            spells[-1].append(s)
    return spells


def excused_windows(faults: Sequence[Fault], flush_period: float) -> list[tuple[int, int]]:
    """Where a recorder loss is excused [ns]:
    - a recorder kill: from `flush_period` × 2 before it (what a killed recorder had not yet written, by
      its design) until the restarted one recorded again;
    - a garbage burst on every key: from its start until the services are at full rate again, plus
      `flush_period` × 2. The flood fills the transport's queues, and Zenoh drops a message rather than block
      its publisher (congestion control DROP, the default): a message that never reached the recorder is not
      one the recorder lost (seen: one tracker command 0.15 s into a burst).
    The killed publishers need no window: what an instance sent after its last recorded message is only
    counted for the last instance of each service."""
    now = time.time_ns()
    windows = [(f.t_ns - int(2e9 * flush_period), f.t_recovered_ns or f.t_back_ns or now)
               for f in faults if f.kind == "kill" and f.target == "recorder"]
    windows += [(f.t_ns, (f.t_recovered_ns or f.t_back_ns or now) + int(2e9 * flush_period))
                for f in faults if f.kind == "garbage"]
    return windows


def numbered_logs(path: Path) -> list[Path]:
    """`L.mcap` and the files restarted recorders wrote beside it (L.1.mcap, L.2.mcap, …), in order."""
    out = [path] if path.exists() else []
    i = 1
    while (p := path.with_name(f"{path.stem}.{i}{path.suffix}")).exists():
        out.append(p)
        i += 1
    return out
