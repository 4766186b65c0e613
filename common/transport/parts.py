"""The pieces of a service's runtime: typed publishers, throttled logging, subscriptions that park raw
samples, freshness of the latest inputs, and the worker's jobs."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeAlias, cast

import zenoh
from pydantic import BaseModel

from common.codec import ENCODING, encode
from common.messages import Header, Stamped
from common.transport.settings import (
    M,
)

if TYPE_CHECKING:  # the runtime owns these parts
    from common.transport.service import ServiceRuntime


# -- the runtime -----------------------------------------------------------------------
ParkedSample: TypeAlias = "zenoh.Sample | _Stamped"
"""What a subscription parks: a zenoh sample, or a RawSample stamped on arrival (`_Stamped`)."""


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


@dataclass(frozen=True)
class AdminRequest:
    key: str
    parameters: dict[str, str]
    payload: bytes | None


AdminHandler = Callable[[AdminRequest], "BaseModel | Mapping[str, Any] | bytes"]


class _Throttle:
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


class TypedPublisher(Generic[M]):
    """Publishes messages of one type on one key; stamps stamp_ns, seq, source and run, keeps cycle."""

    def __init__(self, runtime: ServiceRuntime, key: str, model: type[M], zpub: zenoh.Publisher, counted: bool):
        self.key = key
        self.model = model
        self._rt = runtime
        self._zpub = zpub
        self._counted = counted
        self._seq = 0
        self._lock = threading.Lock()
        self._encoding = zenoh.Encoding(ENCODING)

    def put(self, msg: M) -> M:
        """Stamp and publish `msg`; returns the message as sent."""
        if type(msg) is not self.model:
            raise TypeError(f"{self.key} carries {self.model.__name__}, got {type(msg).__name__}")
        t0 = time.perf_counter()
        with self._lock:
            seq = self._seq
            self._seq += 1
        header = cast(Stamped, msg).header.model_copy(update={"stamp_ns": time.time_ns(), "seq": seq, "source": self._rt.service,
                                                              "run": self._rt.run_id})
        sent = msg.model_copy(update={"header": header})
        self._zpub.put(encode(sent), encoding=self._encoding)
        if self._counted:
            self._rt._count_published(self.key)
            self._rt.observe_latency(f"{self._rt.leaf(self.key)}.send", (time.perf_counter() - t0) * 1e3)
        return sent

    @property
    def matched(self) -> bool:
        """True when at least one subscriber matches the key."""
        status: Any = self._zpub.matching_status  # a MatchingStatus; zenoh's stub says bool
        return bool(status.matching)


class _Subscription:
    """A subscription's parked samples and counters; the worker drains it."""

    def __init__(self, rt: ServiceRuntime, key: str, deliver: Callable[[Any], None], maxlen: int | None):
        self.key = key
        self._rt = rt
        self._deliver = deliver
        # each sample with its arrival time (time.time_ns() in the Zenoh callback)
        self._latest: dict[str, tuple[ParkedSample, int]] | None = {} if maxlen is None else None
        self._queue: deque[tuple[ParkedSample, int]] | None = None if maxlen is None else deque(maxlen=maxlen)
        self.queued = False  # in the runtime's ready queue
        self.arrived = 0
        self.dropped = 0
        self.zsub: zenoh.Subscriber[None] | None = None

    def on_sample(self, sample: ParkedSample) -> None:
        """Zenoh callback thread: park the sample, wake the worker, return."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        rt = self._rt
        parked = (sample, time.time_ns())
        if self._latest is not None and rt.run_id and isinstance(sample, zenoh.Sample):
            # another run's message must not supersede this run's parked one: judged here, before parking
            why = rt._foreign_payload(sample.payload.to_bytes())
            if why is not None:
                with rt._cond:
                    self.arrived += 1
                rt._reject(self.key, str(sample.key_expr), why)
                return
        with rt._cond:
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
            if not self.queued:
                self.queued = True
                rt._ready.append(self)
                rt._cond.notify()

    def parked(self) -> int:
        if self._latest is not None:
            return len(self._latest)
        assert self._queue is not None
        return len(self._queue)

    def take(self) -> tuple[ParkedSample, int]:
        """Worker, under the runtime lock: the next sample and its arrival [ns]; re-queues itself if more are parked."""
        if self._latest is not None:
            parked = self._latest.pop(next(iter(self._latest)))
            more = bool(self._latest)
        else:
            assert self._queue is not None
            parked = self._queue.popleft()
            more = bool(self._queue)
        if more:
            self._rt._ready.append(self)
        else:
            self.queued = False
        return parked

    def run(self, parked: tuple[ParkedSample, int] | None) -> None:
        assert parked is not None  # take() gives every subscription's run a sample
        sample, self._rt.arrival_ns = parked
        self._deliver(sample)


class _Freshness:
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


class _Stamped:
    """A RawSample parked like a zenoh.Sample (what `_Subscription.on_sample` reads of one)."""

    kind = zenoh.SampleKind.PUT
    __slots__ = ("key_expr", "raw")

    def __init__(self, raw: RawSample):
        self.raw = raw
        self.key_expr = raw.key


class _Job:
    """A one-off piece of work for the worker (admin requests, call_soon); `cancel` runs instead when the
    runtime closes before the worker got to it (an admin query is dropped, so its caller stops waiting)."""

    def __init__(self, fn: Callable[[], None], cancel: Callable[[], None] | None = None):
        self.fn = fn
        self._cancel = cancel

    def cancel(self) -> None:
        if self._cancel is not None:
            self._cancel()

    def take(self) -> None:
        return None

    def run(self, _: tuple[ParkedSample, int] | None) -> None:
        self.fn()

