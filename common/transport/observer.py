"""Watching one run from outside its services (chaos, the benches, the CLI's report): typed feeds of the keys
asked for, of that run only.

A run is told apart by the run id every publisher stamps on its messages' headers (runs.py): a feed hands out
only the messages of its observer's run, and counts, never raises on, the payloads that are no message of its
type (a garbage burst, a fuzzer) and the messages of another run on the same router. Its Zenoh callback only
parks the payload with its arrival time, so watching never slows the router's delivery; `take` decodes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Generic, Self

import zenoh

from common import topics
from common.codec import DecodeError, decode
from common.messages import DiagnosticsMsg
from common.transport.runs import foreign_message
from common.transport.settings import M, ZenohSettings, open_session, quietly

log = logging.getLogger("fcp.observer")


@dataclass(frozen=True)
class Observed(Generic[M]):
    """One message of the observed run, as it arrived."""

    key: str  # the key it arrived on
    message: M
    arrival_ns: int  # time.time_ns() in the Zenoh callback
    payload: bytes  # as sent


@dataclass(frozen=True)
class FeedCounts:
    taken: int  # messages of the run handed out by `take`
    invalid: int  # payloads that are no message of the feed's type
    foreign: int  # messages of another run


class Feed(Generic[M]):
    """The messages of one key expression, of one type and of one run, in arrival order (a queue: `take` hands
    out what arrived since the last `take`; everything is kept until then)."""

    def __init__(self, key: str, model: type[M], run_id: str):
        self.key = key
        self.model = model
        self._run_id = run_id
        self._lock = threading.Lock()  # the parked samples and the counts: held briefly by the Zenoh callback
        self._taking = threading.Lock()  # one `take` at a time, so each hands out the next messages in order
        self._parked: list[tuple[str, bytes, int]] = []
        self._taken = self._invalid = self._foreign = 0

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: park the payload with its arrival time, return."""
        t = time.time_ns()
        if sample.kind != zenoh.SampleKind.PUT:
            return
        parked = (str(sample.key_expr), sample.payload.to_bytes(), t)
        with self._lock:
            self._parked.append(parked)

    def take(self) -> list[Observed[M]]:
        """The messages of the run that arrived since the last `take`, decoded, in arrival order."""
        with self._taking:
            with self._lock:
                parked, self._parked = self._parked, []
            out: list[Observed[M]] = []
            invalid = foreign = 0
            for key, payload, t in parked:
                try:
                    msg = decode(payload, self.model)
                except DecodeError as err:
                    invalid += 1
                    log.debug("invalid payload on %s: %s", key, err)
                    continue
                if foreign_message(msg, self._run_id) is not None:
                    foreign += 1
                    continue
                out.append(Observed(key, msg, t, payload))
            with self._lock:
                self._taken += len(out)
                self._invalid += invalid
                self._foreign += foreign
            return out

    def counts(self) -> FeedCounts:
        """What `take` handed out and dropped so far (a payload is judged when taken, not when it arrives)."""
        with self._lock:
            return FeedCounts(self._taken, self._invalid, self._foreign)


@dataclass(frozen=True)
class AliveChange:
    """A liveliness token of a service instance appeared (`up`) or went, as seen at `t_ns` (time.time_ns())."""

    t_ns: int
    service: str
    instance: str
    up: bool


class AliveFeed:
    """The liveliness changes of one namespace, in arrival order, the tokens already there first (history).
    Not filtered by run: a token carries no run id (a run's namespace of its own tells its tokens apart)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._changes: list[AliveChange] = []

    def on_sample(self, sample: zenoh.Sample) -> None:
        t = time.time_ns()
        try:
            alive = topics.parse_alive(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            self._changes.append(AliveChange(t, alive.service, alive.instance, sample.kind == zenoh.SampleKind.PUT))

    def take(self) -> list[AliveChange]:
        """The changes since the last `take`."""
        with self._lock:
            out, self._changes = self._changes, []
        return out


class RunObserver:
    """Feeds of one run's messages on a Zenoh session: an existing one (closed by its owner), or one of its own
    (`open`, closed by `close`). Use as a context manager, or `close()` in a `finally`."""

    def __init__(self, session: zenoh.Session, run_id: str, *, owns_session: bool = False):
        self.session = session
        self.run_id = topics.chunk(run_id, "run id")
        self._owns_session = owns_session
        self._entities: list[Any] = []

    @classmethod
    def open(cls, settings: ZenohSettings) -> RunObserver:
        """An observer of `settings.run_id` on a session of its own, opened per `settings`."""
        run_id = topics.chunk(settings.run_id, "run id")  # before a session is opened for nothing
        return cls(open_session(settings), run_id, owns_session=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def feed(self, key: str, model: type[M]) -> Feed[M]:
        """A new feed of the messages of type `model` on key expression `key`."""
        feed = Feed(key, model, self.run_id)
        self._entities.append(self.session.declare_subscriber(key, feed.on_sample))
        return feed

    def alive(self, namespace: str) -> AliveFeed:
        """A new feed of the liveliness changes of `namespace`."""
        feed = AliveFeed()
        self._entities.append(self.session.liveliness().declare_subscriber(topics.alive_all(namespace),
                                                                           feed.on_sample, history=True))
        return feed

    def close(self) -> None:
        """Undeclare every feed's subscription (what they parked can still be taken); close an own session."""
        entities, self._entities = self._entities, []
        for ent in reversed(entities):
            quietly(ent.undeclare)
        if self._owns_session:
            self._owns_session = False
            quietly(self.session.close)


class DiagnosticsWatch:
    """The newest Diagnostics of each service instance of the observed run in `namespace`. An instance publishes
    its final counters as it closes (state "closing"); a killed one sends none, its last is kept."""

    def __init__(self, observer: RunObserver, namespace: str):
        self._feed = observer.feed(topics.diag_all(namespace), DiagnosticsMsg)
        self._lock = threading.Lock()
        self._latest: dict[tuple[str, str], DiagnosticsMsg] = {}

    def latest(self) -> dict[tuple[str, str], DiagnosticsMsg]:
        """The newest Diagnostics by (service, instance), as of now."""
        with self._lock:
            for seen in self._feed.take():
                d = seen.message
                old = self._latest.get((d.service, d.instance))
                if old is None or d.header.stamp_ns >= old.header.stamp_ns:
                    self._latest[(d.service, d.instance)] = d
            return dict(self._latest)

    def closed(self, names: Sequence[str], timeout: float, poll: float = 0.02) -> dict[str, list[DiagnosticsMsg]]:
        """The last Diagnostics of every instance of each of `names`, oldest first, once its newest instance
        closed (state "closing") — waiting up to `timeout` [s]; a name whose newest instance did not close is
        left out."""
        deadline = time.monotonic() + timeout
        while True:
            by_name: dict[str, list[DiagnosticsMsg]] = {}
            for (service, _), d in self.latest().items():
                if service in names:
                    by_name.setdefault(service, []).append(d)
            ordered = {n: sorted(ds, key=lambda d: d.header.stamp_ns) for n, ds in by_name.items()}
            done = {n: ds for n, ds in ordered.items() if ds[-1].state == "closing"}
            if len(done) == len(names) or time.monotonic() > deadline:
                return done
            time.sleep(poll)
