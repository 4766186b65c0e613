"""A service's subscriptions: samples parked by the Zenoh callback for the worker, and what makes an input stale."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeAlias

import zenoh

from common.messages import Header
from common.transport.runs import foreign_payload
from common.transport.worker import Worker


@dataclass(frozen=True)
class RawSample:
    """A payload as received, for consumers that store bytes (the recorder)."""

    key: str
    payload: bytes
    arrival_ns: int  # time.time_ns() at reception


@dataclass(frozen=True)
class SubscriptionStats:
    arrived: int  # samples the Zenoh callback parked
    parked: int  # samples waiting for the worker now
    dropped: int  # superseded (latest) or evicted (queue) before the worker took them


class StampedRaw:
    """A RawSample parked like a zenoh.Sample (what `Subscription.on_sample` reads of one)."""

    kind = zenoh.SampleKind.PUT
    __slots__ = ("key_expr", "raw")

    def __init__(self, raw: RawSample):
        self.raw = raw
        self.key_expr = raw.key


ParkedSample: TypeAlias = "zenoh.Sample | StampedRaw"
"""What a subscription parks: a zenoh sample, or a RawSample stamped on arrival."""
Deliver: TypeAlias = Callable[[Any, int], None]
"""The worker's handling of one parked sample and its arrival time [ns] (time.time_ns() in the Zenoh callback)."""
Reject: TypeAlias = Callable[[str, str], None]
"""Count and log one rejected payload: (the key it arrived on, why)."""


class Subscription:
    """One subscription's parked samples and counters, guarded by the worker's lock; the worker drains it.

    `maxlen` None: the newest sample of each key (a later one supersedes a parked one, counted as dropped);
    else a queue of up to `maxlen` (overflow evicts the oldest, counted). With a `run_id`, a latest-value
    subscription judges a sample's run before parking it (`reject`: another run's must not supersede this run's).
    """

    def __init__(self, key: str, deliver: Deliver, maxlen: int | None, worker: Worker, run_id: str = "",
                 reject: Reject | None = None):
        self.key = key
        self._deliver = deliver
        self._worker = worker
        self._run_id = run_id
        self._reject = reject
        self._latest: dict[str, tuple[ParkedSample, int]] | None = {} if maxlen is None else None
        self._queue: deque[tuple[ParkedSample, int]] | None = None if maxlen is None else deque(maxlen=maxlen)
        self._queued = False  # in the worker's ready queue
        self.arrived = 0
        self.dropped = 0
        self.zsub: zenoh.Subscriber[None] | None = None

    def on_sample(self, sample: ParkedSample) -> None:
        """Zenoh callback thread: park the sample with its arrival time, wake the worker, return."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        parked = (sample, time.time_ns())
        worker = self._worker
        if self._latest is not None and self._run_id and isinstance(sample, zenoh.Sample):
            why = foreign_payload(sample.payload.to_bytes(), self._run_id)
            if why is not None:
                with worker.lock:
                    self.arrived += 1
                if self._reject is not None:
                    self._reject(str(sample.key_expr), why)
                return
        with worker.lock:
            self.arrived += 1
            if self._latest is not None:
                k = str(sample.key_expr)
                if k in self._latest:
                    self.dropped += 1  # superseded before the worker got to it
                self._latest[k] = parked
            else:
                assert self._queue is not None  # a queue subscription when not a latest-value one
                if len(self._queue) == self._queue.maxlen:
                    self.dropped += 1  # the deque evicts the oldest
                self._queue.append(parked)
            if not self._queued:
                self._queued = True
                worker.push(self)

    def parked(self) -> int:
        """Samples waiting for the worker now (under the worker's lock)."""
        if self._latest is not None:
            return len(self._latest)
        assert self._queue is not None
        return len(self._queue)

    def take(self) -> Callable[[], None]:
        """Worker, under its lock: the delivery of the next sample with its arrival time; queues itself again if
        more are parked."""
        if self._latest is not None:
            sample, arrival = self._latest.pop(next(iter(self._latest)))
            more = bool(self._latest)
        else:
            assert self._queue is not None
            sample, arrival = self._queue.popleft()
            more = bool(self._queue)
        if more:
            self._worker.push(self)
        else:
            self._queued = False
        return partial(self._deliver, sample, arrival)


class Freshness:
    """Which decoded messages of one subscription are stale (DESIGN §3: a stage never acts on an old input).

    Rejected, each counted like a malformed payload: a header stamped more than `max_skew` [s] ahead of
    this clock (a far-future stamp would otherwise hide every newer message) or behind the newest
    accepted on the key; a repeat of a recently accepted (source, seq, stamp); and, for a latest-value
    subscription (`ordered`), a message older than the newest accepted from the same source. A restarted
    publisher counts seq from 0 again with newer stamps, so it is accepted; a replayed log is
    consistently old, so it is too.
    """

    def __init__(self, ordered: bool, max_skew: float = 5.0, window: int = 256):
        self.ordered = ordered
        self.max_skew_ns = int(max_skew * 1e9)
        self.newest = 0
        self.by_source: dict[str, int] = {}
        self._recent: deque[tuple[str, int, int]] = deque(maxlen=window)
        self._recent_set: set[tuple[str, int, int]] = set()

    def stale(self, msg: Any) -> str | None:
        """Why `msg` is stale, or None to accept (and remember) it."""
        h = getattr(msg, "header", None)
        if not isinstance(h, Header):
            return None
        now = time.time_ns()
        if h.stamp_ns > now + self.max_skew_ns:
            return f"stale: stamped {(h.stamp_ns - now) / 1e9:.3g} s in the future"
        if h.stamp_ns < self.newest - self.max_skew_ns:
            return f"stale: stamped {(self.newest - h.stamp_ns) / 1e9:.3g} s before the newest on this key"
        ident = (h.source, h.seq, h.stamp_ns)
        if ident in self._recent_set:
            return f"stale: a repeat of {h.source} seq {h.seq}"
        if self.ordered and h.stamp_ns < self.by_source.get(h.source, 0):
            return f"stale: older than the newest from {h.source} (out of order)"
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(ident)
        self._recent_set.add(ident)
        self.newest = max(self.newest, h.stamp_ns)
        self.by_source[h.source] = max(self.by_source.get(h.source, 0), h.stamp_ns)
        return None
