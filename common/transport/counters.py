"""What a service instance counts for its Diagnostics: messages published, received and rejected (by key),
handler errors, the free-form state, notes and latency values, the latency windows, the arrival rates."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.codec import DecodeError
from common.messages import DiagnosticsMsg, Header

LATENCY_WINDOW = 500
"""Latency samples a window keeps by default: Diagnostics carries `<name>.p50/.p99/.max/.last` of them."""


class Throttle:
    """At most one log line per `period` seconds; counts what it held back."""

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last = -float("inf")
        self._held = 0

    def admit(self) -> int | None:
        """None to stay quiet; else the number of events held back since the last line."""
        now = time.monotonic()
        if now - self._last < self.period:
            self._held += 1
            return None
        held, self._held, self._last = self._held, 0, now
        return held


@dataclass(frozen=True)
class Identity:
    """Who counts: what every Diagnostics of one service instance says of itself."""

    service: str
    instance: str
    pid: int
    run_id: str


class Counters:
    """One service instance's counters, under a lock of their own (taken briefly: a status query answered on a
    Zenoh thread never waits on the node). Rejections and handler errors are logged, throttled per key."""

    def __init__(self, identity: Identity, log: logging.Logger):
        self.identity = identity
        self._log = log
        self._lock = threading.Lock()
        self._published = 0
        self._received: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._errors = 0
        self._throttles: dict[str, Throttle] = {}
        self._state = "starting"
        self._notes: list[str] = []
        self._inputs_ready = False  # every input the service needs before a first cycle is in (DiagnosticsMsg.ready)
        self._latency: dict[str, float] = {}
        self._windows: dict[str, deque[float]] = {}
        self._rate_base: dict[str, tuple[int, float]] = {}
        self._rates: dict[str, float] = {}

    # -- counting ------------------------------------------------------------------------
    def watch(self, key: str) -> None:
        """A subscribed key: counted from zero, its rate from now."""
        with self._lock:
            self._received.setdefault(key, 0)
            self._rejected.setdefault(key, 0)
            self._rate_base.setdefault(key, (0, time.monotonic()))

    def sent(self, name: str, ms: float) -> None:
        """One message published by a counted publisher, which took `ms` to stamp, encode and put (window `name`)."""
        with self._lock:
            self._published += 1
        self.observe({name: ms})

    def received(self, key: str) -> None:
        with self._lock:
            self._received[key] += 1

    def reject(self, key: str, sample_key: str, why: DecodeError | str) -> None:
        """One payload of subscription `key` (arrived on `sample_key`) rejected for `why`: counted and logged."""
        with self._lock:
            self._rejected[key] = self._rejected.get(key, 0) + 1
            held = self._throttles.setdefault(f"reject:{key}", Throttle()).admit()
        if held is not None:
            more = f" ({held} more since the last report)" if held else ""
            self._log.warning("rejected payload on %s: %s%s", sample_key, why, more)

    def failed(self, key: str) -> None:
        """A handler of `key` raised: counted and logged with its traceback. Call it from the `except` block."""
        with self._lock:
            self._errors += 1
            held = self._throttles.setdefault(f"error:{key}", Throttle()).admit()
        if held is not None:
            self._log.exception("handler for %s failed%s", key, f" ({held} more since)" if held else "")

    def set_stats(self, *, state: str | None = None, latency_ms: Mapping[str, float] | None = None,
                  notes: Sequence[str] | None = None, ready: bool | None = None) -> None:
        """Set the free-form parts of the next Diagnostics (latency values replace same-named ones)."""
        with self._lock:
            if ready is not None:
                self._inputs_ready = ready
            if state is not None:
                self._state = state
            if latency_ms is not None:
                self._latency.update({k: float(v) for k, v in latency_ms.items()})
            if notes is not None:
                self._notes = list(notes)

    def observe(self, samples: Mapping[str, float], window: int = LATENCY_WINDOW) -> None:
        """One latency sample [ms] per window name, under one hold of the lock (a received message has four)."""
        with self._lock:
            for name, ms in samples.items():
                w = self._windows.get(name)
                if w is None:
                    w = self._windows[name] = deque(maxlen=window)
                w.append(float(ms))

    def update_rates(self, arrived: Mapping[str, int]) -> None:
        """The arrival rate of each key [Hz] since the last update, from its samples `arrived` in all."""
        now = time.monotonic()
        with self._lock:
            for key, n in arrived.items():
                n0, t0 = self._rate_base.get(key, (0, now))
                if now > t0:
                    self._rates[key] = (n - n0) / (now - t0)
                self._rate_base[key] = (n, now)

    # -- the snapshot ----------------------------------------------------------------------
    def diagnostics(self, dropped_by_key: Mapping[str, int]) -> DiagnosticsMsg:
        """A snapshot of the counters, with the subscriptions' `dropped_by_key` (superseded or evicted samples)."""
        me = self.identity
        with self._lock:
            latency = dict(self._latency)
            windows = {k: list(w) for k, w in self._windows.items() if w}
            snapshot: dict[str, Any] = dict(  # noqa: C408 — keyword form, the field names read as in the message
                service=me.service, instance=me.instance, pid=me.pid, state=self._state,
                published=self._published, received=sum(self._received.values()),
                rejected=sum(self._rejected.values()), dropped=sum(dropped_by_key.values()), errors=self._errors,
                rejected_by_key=dict(self._rejected), dropped_by_key=dict(dropped_by_key), rates_hz=dict(self._rates),
                notes=list(self._notes), ready=self._inputs_ready,
            )
        for name, values in windows.items():
            p50, p99 = np.percentile(values, [50, 99])
            latency.update({f"{name}.p50": float(p50), f"{name}.p99": float(p99),
                            f"{name}.max": max(values), f"{name}.last": values[-1]})
        header = Header(stamp_ns=time.time_ns(), seq=0, source=me.service, cycle=0, run=me.run_id)
        return DiagnosticsMsg(header=header, latency_ms=latency, **snapshot)
