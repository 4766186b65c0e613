"""The fault schedule of `fcp chaos` (DESIGN §4, §7): faults injected into a supervised distributed
run, measured from a separate Zenoh observer session of the run (tools/chaos_timelines.py), and the figures of
the chaos report (tools/chaos_figures.py).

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

import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Protocol

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tools.chaos_figures import full_rate_since, stop_latency_ms
from tools.chaos_timelines import Observer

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


class Supervised(Protocol):
    """What the schedule needs of the run's supervisor (`launch.supervisor.Supervisor`)."""

    def pids(self) -> dict[str, int]: ...


class ChaosRun:
    """Injects the schedule into a running `Supervisor` and measures it with an `Observer`."""

    def __init__(self, sup: Supervised, observer: Observer, config: ChaosConfig, frame_period: float,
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
            self._recorder_back(f, up.t_ns)
        else:
            self._recover(f, up.t_ns, "commands" if name == "tracker" else "paths")
        return f

    def _recorder_back(self, f: Fault, back_ns: int) -> None:
        deadline = time.monotonic() + self.config.recovery_timeout
        while time.monotonic() < deadline:
            n = self.obs.recorded_total(timeout=0.3)
            if n:
                f.t_recovered_ns = time.time_ns()
                f.recovery_s = round((f.t_recovered_ns - back_ns) / 1e9, 3)
                return
            time.sleep(0.02)

    def _recover(self, f: Fault, back_ns: int, what: str) -> None:
        """Wait for `what` at full rate again after `back_ns` (the restart, the resume, the burst's end)."""
        t = self._full_rate(back_ns, self.config.recovery_timeout, what)
        if t is not None:
            f.t_recovered_ns = t
            f.recovery_s = round(max(t - back_ns, 0) / 1e9, 3)

    def garbage(self, keys: Sequence[str], seed: int = 0) -> Fault:
        before = self.obs.rejected()
        f = self._new_fault("garbage", "all keys")
        payloads = garbage_payloads(self.config.garbage_per_key, np.random.default_rng(seed))
        for p in payloads:
            for k in keys:
                self.obs.put_raw(k, p)
        f.t_back_ns = back = time.time_ns()
        f.detail["payloads"] = len(payloads) * len(keys)
        f.detail["keys"] = len(keys)
        self._recover(f, back, "paths")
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
        f.t_back_ns = back = time.time_ns()
        f.detail["duration_s"] = self.config.dropout
        self._recover(f, back, "paths")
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
        f.t_back_ns = back = time.time_ns()
        f.detail.update(duration_s=c.throttle, cpu_share=c.throttle_share, paths=len(self._paths()) - paths_before,
                        frames_due=round(c.throttle / self.frame_period))
        self._recover(f, back, "paths")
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
