"""`ServiceRuntime`: one service instance on Zenoh, composed of the transport's parts — a `Worker` that runs every
handler, `Counters` that feed its Diagnostics, typed publishers and subscriptions — with its liveliness token,
admin queryables and lifecycle."""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import zenoh
from pydantic import BaseModel

from common import topics
from common.codec import DecodeError, decode
from common.messages import DiagnosticsMsg, Header
from common.signals import StopRequest
from common.transport import admin
from common.transport.admin import AdminHandler, AdminRequest
from common.transport.client import query_json, query_latest
from common.transport.counters import LATENCY_WINDOW, Counters, Identity
from common.transport.publisher import TypedPublisher
from common.transport.runs import foreign_message, foreign_payload, foreign_query
from common.transport.settings import M, ZenohSettings, open_session, quietly
from common.transport.subscription import (
    Freshness,
    RawSample,
    StampedRaw,
    Subscription,
    SubscriptionStats,
)
from common.transport.worker import Job, Worker

FINAL_LINGER = 0.1
"""[s] the session stays open this long after the final Diagnostics, for it to leave the process."""


def _positive(n: int) -> int:
    if int(n) < 1:
        raise ValueError(f"maxlen must be ≥ 1, got {n}")
    return int(n)


class ServiceRuntime:
    """One service instance on Zenoh: session, publishers, subscribers, liveliness, diagnostics, admin.

    Use as a context manager; declare publishers and subscribers, then `start()` (declares the
    liveliness token and starts the 1 Hz Diagnostics), then `spin()` until asked to stop::

        with ServiceRuntime("bounds", settings, config=cfg) as rt:
            node = BoundsNode(cfg, rt.publisher(topics.corridor(v), CorridorMsg))
            rt.subscribe_latest(topics.partition(v), PartitionMsg, node.on_partition)
            rt.start()
            rt.spin()
    """

    def __init__(
        self,
        service: str,
        settings: ZenohSettings,
        *,
        instance: str | None = None,
        config: BaseModel | None = None,
        diag_period: float = 1.0,
        logger: logging.Logger | None = None,
    ):
        self.service = topics.chunk(service, "service")
        default_instance = f"{topics.sanitize_chunk(socket.gethostname())}-{os.getpid()}"
        self.instance = topics.chunk(instance or default_instance, "instance")
        self.namespace = settings.namespace
        self.run_id = settings.run_id  # stamped on what it publishes; what another run publishes is rejected
        self.settings = settings
        self.config = config
        self.pid = os.getpid()
        self.log = logger or logging.getLogger(f"fcp.{service}")
        self._diag_period = diag_period

        self._worker = Worker(f"{service}-worker")
        self._counters = Counters(Identity(self.service, self.instance, self.pid, self.run_id), self.log)
        self._closed = False
        self._stop = StopRequest()  # request_stop, a signal (stop_on_signal), close
        self._entities: list[Any] = []  # undeclared in reverse order on close
        self._subs: list[Subscription] = []  # guarded by the worker's lock
        self._publishers: dict[str, TypedPublisher[Any]] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._diag_thread: threading.Thread | None = None

        self.session = open_session(settings)
        try:
            self._worker.start()
            diag_key = topics.diag(self.namespace, self.service)
            # blocking, unbatched: the final Diagnostics at close (the run's report counts on it) is never
            # dropped on a congested link nor left in a batch when the session closes
            self._diag_pub = self._declare_publisher(diag_key, DiagnosticsMsg, counted=False, express=True,
                                                     block=True)
            # answered on the Zenoh thread: a counter snapshot takes the locks briefly, never waits on the node
            status, config_key = (topics.admin(self.namespace, self.service, w) for w in ("status", "config"))
            self._declare_queryable(status, lambda q: admin.answer_status(q, status, self.diagnostics()))
            self._declare_queryable(config_key, lambda q: admin.answer_config(q, config_key, self.service,
                                                                              self.instance, self.config))
        except BaseException:
            self.close()
            raise

    # -- context -----------------------------------------------------------------------
    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- publishing --------------------------------------------------------------------
    def publisher(self, key: str, model: type[M], *, express: bool = False) -> TypedPublisher[M]:
        """The typed publisher of `key` (one per key: asking again returns the same one)."""
        existing = self._publishers.get(key)
        if existing is not None:
            if existing.model is not model:
                raise ValueError(f"{key} already publishes {existing.model.__name__}")
            return existing
        return self._declare_publisher(key, model, counted=True, express=express)

    def _declare_publisher(self, key: str, model: type[M], counted: bool, express: bool = False,
                           block: bool = False) -> TypedPublisher[M]:
        congestion = zenoh.CongestionControl.BLOCK if block else None
        zpub = self.session.declare_publisher(key, express=express, congestion_control=congestion)
        self._entities.append(zpub)
        pub = TypedPublisher(key, model, zpub, source=self.service, run_id=self.run_id,
                             counters=self._counters if counted else None, send_window=f"{self.leaf(key)}.send")
        if counted:
            self._publishers[key] = pub
        return pub

    # -- subscribing -------------------------------------------------------------------
    def subscribe_latest(self, key: str, model: type[M], on_message: Callable[[M], None]) -> None:
        """Deliver the newest valid message of each key to `on_message` on the worker thread.

        Messages that arrive while the worker is busy replace the parked one (counted as dropped):
        a slow consumer always sees the latest state and memory stays at one sample per key.
        """
        self._subscribe(key, self._typed(key, model, on_message, ordered=True), maxlen=None)

    def subscribe_queue(self, key: str, model: type[M], on_message: Callable[[M], None], maxlen: int = 100) -> None:
        """Deliver every valid message in order, up to `maxlen` parked (overflow evicts the oldest, counted)."""
        self._subscribe(key, self._typed(key, model, on_message), maxlen=_positive(maxlen))

    def subscribe_raw(self, key: str, on_sample: Callable[[RawSample], None], maxlen: int = 10_000) -> None:
        """Deliver every payload undecoded (for the recorder), queued like `subscribe_queue`;
        `arrival_ns` is taken in the Zenoh callback, before any queueing."""

        def deliver(parked: StampedRaw, _arrival_ns: int) -> None:
            why = foreign_payload(parked.raw.payload, self.run_id)
            if why is not None:
                self._counters.reject(key, parked.raw.key, why)
                return
            self._counters.received(key)
            self._call(key, on_sample, parked.raw)

        self._subscribe(key, deliver, maxlen=_positive(maxlen), stamp=True)

    def subscribe_foreign(self, key: str, decoder: Callable[[bytes], Any], on_message: Callable[[Any], None],
                          maxlen: int | None = None) -> None:
        """Like `subscribe_latest` (maxlen None) or `subscribe_queue` for payloads of a foreign encoding
        (e.g. ROS messages): `decoder` turns bytes into the value or raises DecodeError (counted in rejected)."""
        self._subscribe(key, self._typed(key, decoder, on_message), maxlen=None if maxlen is None else _positive(maxlen))

    def _typed(self, key: str, model: type[M] | Callable[[bytes], Any], on_message: Callable[[Any], None],
               ordered: bool = False) -> Callable[[zenoh.Sample, int], None]:
        parse = model if not isinstance(model, type) else (lambda payload: decode(payload, model))
        fresh = Freshness(ordered)
        leaf = self.leaf(key)
        counters = self._counters

        def deliver(sample: zenoh.Sample, arrival_ns: int) -> None:
            taken = time.time_ns()
            try:
                msg = parse(sample.payload.to_bytes())
            except DecodeError as err:
                counters.reject(key, str(sample.key_expr), err)
                return
            why = self.foreign(msg) or fresh.stale(msg)
            if why is not None:
                counters.reject(key, str(sample.key_expr), why)
                return
            counters.received(key)
            decoded = time.time_ns()
            self._call(key, on_message, msg)
            self._observe_receipt(leaf, msg, arrival_ns, taken, decoded, time.time_ns())

        return deliver

    def leaf(self, key: str) -> str:
        """A key without this namespace's prefix (`frenet/obstacles`): how latency names call it."""
        prefix = f"{topics.ROOT}/{self.namespace}/"
        return key.removeprefix(prefix)

    def _observe_receipt(self, leaf: str, msg: Any, arrival: int, taken: int, decoded: int, handled: int) -> None:
        """One received message's times [ns] as latency windows `<leaf>.hop` (its publish stamp → the Zenoh
        callback: on one machine, whose clock both read), `.wait` (→ the worker takes it), `.decode` (decode and
        checks) and `.handle` (the handler, whatever it publishes included)."""
        h = getattr(msg, "header", None)
        spans = {"wait": taken - arrival, "decode": decoded - taken, "handle": handled - decoded}
        if isinstance(h, Header) and h.stamp_ns:
            spans["hop"] = arrival - h.stamp_ns
        self._counters.observe({f"{leaf}.{what}": max(ns, 0) / 1e6 for what, ns in spans.items()})

    def foreign(self, msg: Any) -> str | None:
        """Why `msg` is not of this process's run (its header's run id differs), or None to accept it.
        A process outside any run (run id '') accepts every run; a message without a header is accepted."""
        return foreign_message(msg, self.run_id)

    def _subscribe(self, key: str, deliver: Callable[[Any, int], None], maxlen: int | None,
                   stamp: bool = False) -> None:
        sub = Subscription(key, deliver, maxlen, self._worker, self.run_id,
                           reject=lambda sample_key, why: self._counters.reject(key, sample_key, why))
        self._counters.watch(key)
        with self._worker.lock:
            self._subs.append(sub)
        callback: Callable[[zenoh.Sample], None] = sub.on_sample
        if stamp:
            def callback(sample: zenoh.Sample) -> None:
                if sample.kind == zenoh.SampleKind.PUT:
                    raw = RawSample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
                    sub.on_sample(StampedRaw(raw))
        sub.zsub = self.session.declare_subscriber(key, callback)
        self._entities.append(sub.zsub)

    def _call(self, key: str, fn: Callable[[Any], None], arg: Any) -> None:
        try:
            fn(arg)
        except Exception:  # noqa: BLE001 — counted and logged with its traceback (Counters.failed); delivery goes on
            self._counters.failed(key)

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run `fn` on the worker thread (serialised with the message handlers)."""
        self._worker.submit(Job(lambda: self._call("call_soon", lambda _: fn(), None)))

    # -- admin -------------------------------------------------------------------------
    def add_admin(self, what: str, handler: AdminHandler) -> str:
        """Answer queries on admin(v, service, what) with `handler`, run on the worker thread.

        The handler returns a message (sent msgpack-encoded), a mapping (sent as JSON) or bytes;
        an exception is sent back as a reply error. Returns the key.
        """
        key = topics.admin(self.namespace, self.service, what)

        def on_query(query: zenoh.Query) -> None:
            req = AdminRequest.of(query)
            job = Job(lambda: admin.answer(query, key, handler, req, self.log), cancel=lambda: quietly(query.drop))
            if not self._worker.submit(job):  # no answer, but no wait either: a dropped query is final at once
                quietly(query.drop)

        self._declare_queryable(key, on_query)
        return key

    def _declare_queryable(self, key: str, on_query: Callable[[zenoh.Query], None]) -> None:
        def guarded(query: zenoh.Query) -> None:
            why = foreign_query(query, self.run_id)
            if why is None:
                on_query(query)
                return
            self._counters.reject(key, str(query.key_expr), why)  # answered, so the querier need not wait for it
            quietly(lambda: query.reply_err(why.encode()))
            quietly(query.drop)

        self._entities.append(self.session.declare_queryable(key, guarded))

    # -- queryables, foreign publishers, liveliness: what a node declares beyond typed pub/sub --------
    def queryable(self, key: str, answer: Callable[[], BaseModel]) -> None:
        """Answer every query on `key` with `answer()`, msgpack-encoded, on the Zenoh thread: `answer`
        must not block (it returns a message built beforehand, so answering never waits on the node)."""

        def on_query(query: zenoh.Query) -> None:
            try:
                admin.reply_msgpack(query, key, answer())
            except Exception as err:  # noqa: BLE001 — a closing session or a gone querier: nothing to answer
                self.log.debug("query on %s not answered: %s", key, err)
            finally:
                quietly(query.drop)

        self._declare_queryable(key, on_query)

    def raw_publisher(self, key: str, *, express: bool = False) -> Callable[[bytes], None]:
        """The `put` of a publisher of payloads in a foreign encoding (e.g. ROS messages), sent as given
        and not counted in `published`; undeclared on close."""
        zpub = self.session.declare_publisher(key, express=express)
        self._entities.append(zpub)
        return lambda payload: zpub.put(payload)

    def on_token_lost(self, service: str, on_lost: Callable[[str], None]) -> None:
        """Call `on_lost(instance)` on the worker thread whenever an instance of `service` in this
        namespace loses its liveliness token (it stopped, died or lost the router)."""

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.DELETE:
                return
            try:
                alive = topics.parse_alive(str(sample.key_expr))
            except ValueError:
                return
            if alive.service == service:
                self.call_soon(lambda: on_lost(alive.instance))

        sub = self.session.liveliness().declare_subscriber(topics.alive_all(self.namespace), on_token)
        self._entities.append(sub)

    def query_latest(self, key: str, model: type[M], *, timeout: float = 2.0) -> M | None:
        """`client.query_latest` of this run: the message a queryable on data key `key` answers with (the bridge's
        route, bounds' newest corridor). Blocks up to `timeout` [s]: call it off the worker."""
        return query_latest(self.session, key, model, run_id=self.run_id, timeout=timeout, log=self.log)

    def query_json(self, key: str, *, timeout: float = 1.0) -> list[dict[str, Any]]:
        """`client.query_json` of this run (another run's instances answer with an error). Blocks up to `timeout`
        [s]: call it off the worker."""
        return query_json(self.session, key, run_id=self.run_id, timeout=timeout)

    # -- diagnostics -------------------------------------------------------------------
    def set_stats(
        self,
        *,
        state: str | None = None,
        latency_ms: Mapping[str, float] | None = None,
        notes: Sequence[str] | None = None,
        ready: bool | None = None,
    ) -> None:
        """Set the free-form parts of the next Diagnostics (latency values replace same-named ones)."""
        self._counters.set_stats(state=state, latency_ms=latency_ms, notes=notes, ready=ready)

    def observe_latency(self, name: str, ms: float, window: int = LATENCY_WINDOW) -> None:
        """Record one latency sample; Diagnostics carries `<name>.p50/.p99/.max/.last` of the last `window`."""
        self._counters.observe({name: ms}, window)

    def skip(self, key: str) -> None:
        """Count a delivered message of `key` that its handler skips for a newer one as dropped (`dropped_by_key`)."""
        with self._worker.lock:
            next(s for s in self._subs if s.key == key).dropped += 1

    def subscription_stats(self) -> dict[str, SubscriptionStats]:
        """Per subscribed key: samples arrived, parked now, dropped (summed over subscriptions of a key)."""
        out: dict[str, SubscriptionStats] = {}
        with self._worker.lock:
            for sub in self._subs:
                o = out.get(sub.key, SubscriptionStats(0, 0, 0))
                out[sub.key] = SubscriptionStats(
                    arrived=o.arrived + sub.arrived, parked=o.parked + sub.parked(), dropped=o.dropped + sub.dropped
                )
        return out

    def diagnostics(self) -> DiagnosticsMsg:
        """A snapshot of the counters, as published on diag(v, service) and answered by status."""
        stats = self.subscription_stats()
        return self._counters.diagnostics({key: s.dropped for key, s in stats.items()})

    def publish_diagnostics(self) -> DiagnosticsMsg:
        """Publish one Diagnostics now (the 1 Hz timer calls this)."""
        self._counters.update_rates({key: s.arrived for key, s in self.subscription_stats().items()})
        return self._diag_pub.put(self.diagnostics())

    def _diag_loop(self) -> None:
        while not self._stop.wait_set(self._diag_period):  # no 50 ms polling: close() sets it
            try:
                self.publish_diagnostics()
            except Exception as err:  # noqa: BLE001 — a closing session must not kill the process with a traceback
                if not self._worker.closing:
                    self.log.warning("diagnostics not published: %s", err)

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Declare the liveliness token and start the 1 Hz Diagnostics (after declaring pubs/subs)."""
        if self._token is not None:
            return
        self._token = self.session.liveliness().declare_token(topics.alive(self.namespace, self.service, self.instance))
        self.set_stats(state="running")
        self._diag_thread = threading.Thread(target=self._diag_loop, name=f"{self.service}-diag", daemon=True)
        self._diag_thread.start()

    def request_stop(self) -> None:
        """Make `spin` return (from any thread; a signal handler calls `stop_on_signal`)."""
        self._stop.set()

    def stop_on_signal(self, *_: object) -> None:
        """`request_stop` for a signal handler: takes no lock (common/signals.py says why)."""
        self._stop.on_signal()

    def spin(self, timeout: float | None = None) -> None:
        """Block until `request_stop`, SIGINT/SIGTERM (when called on the main thread) or `timeout` [s]."""
        restore = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                restore[sig] = signal.signal(sig, self.stop_on_signal)
        try:
            self._stop.wait(timeout)
        finally:
            for sig, handler in restore.items():
                signal.signal(sig, handler)

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.set_stats(state="closing")
            self._stop.set()
            if self._token is not None:
                quietly(self._token.undeclare)
            self._worker.close()
            if self._diag_thread is not None and self._diag_thread is not threading.current_thread():
                self._diag_thread.join(timeout=5.0)
            if self._token is not None:
                # The final counters, once nothing publishes any more: a run's report and the
                # recorder (stopped last) see what each service published in all.
                try:
                    self.publish_diagnostics()
                    # a put returns once queued: a loaded machine's clean-clone CI lost a governor's final
                    # Diagnostics (its counters left out of the run's report) when the session closed at once
                    time.sleep(FINAL_LINGER)
                except Exception as err:  # noqa: BLE001 — a session already gone: nothing more to send
                    self.log.warning("final diagnostics not published: %s", err)
            for ent in reversed(self._entities):
                quietly(ent.undeclare)
        finally:
            quietly(self.session.close)

