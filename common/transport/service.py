"""`ServiceRuntime`: one service instance on Zenoh."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self, cast

import numpy as np
import zenoh
from pydantic import BaseModel

from common import topics
from common.codec import ENCODING, DecodeError, decode, encode, header_of
from common.messages import DiagnosticsMsg, Header
from common.signals import StopRequest
from common.transport.parts import (
    AdminHandler,
    AdminRequest,
    RawSample,
    SubscriptionStats,
    TypedPublisher,
    _Freshness,
    _Job,
    _Stamped,
    _Subscription,
    _Throttle,
)
from common.transport.settings import (
    M,
    ZenohSettings,
    _positive,
    _quietly,
    foreign_query,
    open_session,
    query_admin,
)

FINAL_LINGER = 0.1
"""[s] the session stays open this long after the final Diagnostics, for it to leave the process."""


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

        self._cond = threading.Condition(threading.Lock())
        self.arrival_ns = 0  # the worker's current sample: when the Zenoh callback parked it [ns]
        self._ready: deque[_Subscription | _Job] = deque()
        self._closing = False
        self._closed = False
        self._stop = StopRequest()  # request_stop, a signal (stop_on_signal), close
        self._entities: list[Any] = []  # undeclared in reverse order on close
        self._subs: list[_Subscription] = []
        self._publishers: dict[str, TypedPublisher[Any]] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._diag_thread: threading.Thread | None = None

        self._published = 0
        self._received: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._errors = 0
        self._throttles: dict[str, _Throttle] = {}
        self._state = "starting"
        self._notes: list[str] = []
        self._inputs_ready = False  # every input the service needs before a first cycle is in (DiagnosticsMsg.ready)
        self._latency: dict[str, float] = {}
        self._latency_windows: dict[str, deque[float]] = {}
        self._rate_base: dict[str, tuple[int, float]] = {}
        self._rates: dict[str, float] = {}

        self.session = open_session(settings)
        try:
            self._worker = threading.Thread(target=self._work, name=f"{service}-worker", daemon=True)
            self._worker.start()
            diag_key = topics.diag(self.namespace, self.service)
            # blocking, unbatched: the final Diagnostics at close (the run's report counts on it) is never
            # dropped on a congested link nor left in a batch when the session closes
            self._diag_pub = self._declare_publisher(diag_key, DiagnosticsMsg, counted=False, express=True,
                                                     block=True)
            self._declare_queryable(topics.admin(self.namespace, self.service, "status"), self._answer_status)
            self._declare_queryable(topics.admin(self.namespace, self.service, "config"), self._answer_config)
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
        pub = TypedPublisher(self, key, model, zpub, counted)
        if counted:
            self._publishers[key] = pub
        return pub

    def _count_published(self, key: str) -> None:
        with self._cond:
            self._published += 1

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

        def deliver(parked: _Stamped) -> None:
            why = self._foreign_payload(parked.raw.payload)
            if why is not None:
                self._reject(key, parked.raw.key, why)
                return
            self._count_received(key)
            self._call(key, on_sample, parked.raw)

        self._subscribe(key, deliver, maxlen=_positive(maxlen), stamp=True)

    def subscribe_foreign(self, key: str, decoder: Callable[[bytes], Any], on_message: Callable[[Any], None],
                          maxlen: int | None = None) -> None:
        """Like `subscribe_latest` (maxlen None) or `subscribe_queue` for payloads of a foreign encoding
        (e.g. ROS messages): `decoder` turns bytes into the value or raises DecodeError (counted in rejected)."""
        self._subscribe(key, self._typed(key, decoder, on_message), maxlen=None if maxlen is None else _positive(maxlen))

    def _typed(self, key: str, model: type[M] | Callable[[bytes], Any], on_message: Callable[[Any], None],
               ordered: bool = False) -> Callable[[zenoh.Sample], None]:
        parse = model if not isinstance(model, type) else (lambda payload: decode(payload, model))
        fresh = _Freshness(ordered)

        leaf = self.leaf(key)

        def deliver(sample: zenoh.Sample) -> None:
            arrival, taken = self.arrival_ns, time.time_ns()
            try:
                msg = parse(sample.payload.to_bytes())
            except DecodeError as err:
                self._reject(key, str(sample.key_expr), err)
                return
            why = self.foreign(msg) or fresh.stale(msg)
            if why is not None:
                self._reject(key, str(sample.key_expr), why)
                return
            self._count_received(key)
            decoded = time.time_ns()
            self._call(key, on_message, msg)
            self._observe_receipt(leaf, msg, arrival, taken, decoded, time.time_ns())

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
        self._observe_latencies({f"{leaf}.{what}": max(ns, 0) / 1e6 for what, ns in spans.items()})

    def foreign(self, msg: Any) -> str | None:
        """Why `msg` is not of this process's run (its header's run id differs), or None to accept it.
        A process outside any run (run id '') accepts every run; a message without a header is accepted."""
        h = getattr(msg, "header", None)
        if not self.run_id or not isinstance(h, Header) or h.run == self.run_id:
            return None
        return f"foreign run {h.run or '(none)'} (this run {self.run_id})"

    def _foreign_payload(self, payload: bytes) -> str | None:
        """`foreign` for an undecoded payload (the recorder's): its header's run id (`header_of`). A payload
        that is no message is not judged here (the consumer keeps it as rejected)."""
        if not self.run_id:
            return None
        header = header_of(payload)
        if header is None:
            return None
        run = header.get("run", "")
        if not isinstance(run, str) or run == self.run_id:
            return None
        return f"foreign run {run or '(none)'} (this run {self.run_id})"

    def _subscribe(self, key: str, deliver: Callable[[Any], None], maxlen: int | None, stamp: bool = False) -> None:
        sub = _Subscription(self, key, deliver, maxlen)
        with self._cond:
            self._subs.append(sub)
            self._received.setdefault(key, 0)
            self._rejected.setdefault(key, 0)
            self._rate_base.setdefault(key, (0, time.monotonic()))
        callback: Callable[[zenoh.Sample], None] = sub.on_sample
        if stamp:
            def callback(sample: zenoh.Sample) -> None:
                if sample.kind == zenoh.SampleKind.PUT:
                    sub.on_sample(_Stamped(RawSample(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())))
        sub.zsub = self.session.declare_subscriber(key, callback)
        self._entities.append(sub.zsub)

    def _count_received(self, key: str) -> None:
        with self._cond:
            self._received[key] += 1

    def _reject(self, key: str, sample_key: str, err: DecodeError | str) -> None:
        with self._cond:
            self._rejected[key] = self._rejected.get(key, 0) + 1
            held = self._throttles.setdefault(f"reject:{key}", _Throttle()).admit()
        if held is not None:
            more = f" ({held} more since the last report)" if held else ""
            self.log.warning("rejected payload on %s: %s%s", sample_key, err, more)

    def _call(self, key: str, fn: Callable[[Any], None], arg: Any) -> None:
        try:
            fn(arg)
        except Exception:
            with self._cond:
                self._errors += 1
                held = self._throttles.setdefault(f"error:{key}", _Throttle()).admit()
            if held is not None:
                self.log.exception("handler for %s failed%s", key, f" ({held} more since)" if held else "")

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run `fn` on the worker thread (serialised with the message handlers)."""
        with self._cond:
            if self._closing:
                return
            self._ready.append(_Job(lambda: self._call("call_soon", lambda _: fn(), None)))
            self._cond.notify()

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._ready and not self._closing:
                    self._cond.wait()
                if self._closing:
                    return
                task = self._ready.popleft()
                item = task.take()
            task.run(item)

    # -- admin -------------------------------------------------------------------------
    def add_admin(self, what: str, handler: AdminHandler) -> str:
        """Answer queries on admin(v, service, what) with `handler`, run on the worker thread.

        The handler returns a message (sent msgpack-encoded), a mapping (sent as JSON) or bytes;
        an exception is sent back as a reply error. Returns the key.
        """
        key = topics.admin(self.namespace, self.service, what)

        def on_query(query: zenoh.Query) -> None:
            req = AdminRequest(
                key=str(query.key_expr),
                parameters=dict(cast("Mapping[str, str]", query.parameters)),
                payload=None if query.payload is None else query.payload.to_bytes(),
            )
            with self._cond:
                closing = self._closing
                if not closing:
                    self._ready.append(_Job(lambda: self._answer(query, key, handler, req),
                                            cancel=lambda: _quietly(query.drop)))
                    self._cond.notify()
            if closing:  # no answer, but no wait either: a dropped query is final for its caller at once
                _quietly(query.drop)

        self._declare_queryable(key, on_query)
        return key

    def _answer(self, query: zenoh.Query, key: str, handler: AdminHandler, req: AdminRequest) -> None:
        try:
            result = handler(req)
            if isinstance(result, BaseModel):
                query.reply(key, encode(result), encoding=zenoh.Encoding(ENCODING))
            elif isinstance(result, bytes):
                query.reply(key, result)
            else:
                query.reply(key, json.dumps(dict(result)).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as err:  # noqa: BLE001 — any failure of an admin call is the caller's reply
            self.log.warning("admin %s failed: %s", key, err)
            reason = f"{type(err).__name__}: {err}".encode()
            _quietly(lambda: query.reply_err(reason))
        finally:
            _quietly(query.drop)

    def _declare_queryable(self, key: str, on_query: Callable[[zenoh.Query], None]) -> None:
        def guarded(query: zenoh.Query) -> None:
            why = foreign_query(query, self.run_id)
            if why is None:
                on_query(query)
                return
            self._reject(key, str(query.key_expr), why)  # answered, so the querier need not wait for it
            _quietly(lambda: query.reply_err(why.encode()))
            _quietly(query.drop)

        self._entities.append(self.session.declare_queryable(key, guarded))

    def _answer_status(self, query: zenoh.Query) -> None:
        # Answered on the Zenoh thread: a counter snapshot takes the lock briefly and never waits on the node.
        key = topics.admin(self.namespace, self.service, "status")
        diag = self.diagnostics()
        if query.parameters.get("format") == "json":
            query.reply(key, diag.model_dump_json().encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
        else:
            query.reply(key, encode(diag), encoding=zenoh.Encoding(ENCODING))

    def _answer_config(self, query: zenoh.Query) -> None:
        key = topics.admin(self.namespace, self.service, "config")
        body = {
            "service": self.service,
            "instance": self.instance,
            "config": None if self.config is None else self.config.model_dump(mode="json"),
        }
        query.reply(key, json.dumps(body).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)

    # -- queryables, foreign publishers, liveliness: what a node declares beyond typed pub/sub --------
    def queryable(self, key: str, answer: Callable[[], BaseModel]) -> None:
        """Answer every query on `key` with `answer()`, msgpack-encoded, on the Zenoh thread: `answer`
        must not block (it returns a message built beforehand, so answering never waits on the node)."""

        def on_query(query: zenoh.Query) -> None:
            try:
                query.reply(key, encode(answer()), encoding=zenoh.Encoding(ENCODING))
            except Exception as err:  # noqa: BLE001 — a closing session or a gone querier: nothing to answer
                self.log.debug("query on %s not answered: %s", key, err)
            finally:
                _quietly(query.drop)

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
        """The message a queryable on data key `key` answers with (the bridge's route, bounds' newest corridor),
        of this run; None when none answers in `timeout` [s] or the session closes. Blocks: call it off the
        worker."""
        try:
            for reply in self.session.get(key, timeout=timeout):
                if reply.ok is None:
                    continue
                try:
                    msg = decode(reply.ok.payload.to_bytes(), model)
                except DecodeError as err:
                    self.log.debug("query %s: %s", key, err)
                    continue
                if self.foreign(msg) is None:  # not another run's answer on the same router
                    return msg
        except Exception as err:  # noqa: BLE001 — no answer yet, a closing session: the subscription still serves
            self.log.debug("query %s: %s", key, err)
        return None

    def query_json(self, key: str, *, timeout: float = 1.0) -> list[dict[str, Any]]:
        """The JSON-object replies of every instance answering a query on `key` (error replies and
        payloads that are not a JSON object are skipped), of this run (`query_admin`'s run_id: another run's
        instances answer with an error). Blocks up to `timeout` [s]: call it off the worker."""
        out = []
        for reply in query_admin(self.session, key, timeout=timeout, run_id=self.run_id):
            if reply.ok is None:
                continue
            try:
                value = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(value, dict):
                out.append(value)
        return out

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
        with self._cond:
            if ready is not None:
                self._inputs_ready = ready
            if state is not None:
                self._state = state
            if latency_ms is not None:
                self._latency.update({k: float(v) for k, v in latency_ms.items()})
            if notes is not None:
                self._notes = list(notes)

    def observe_latency(self, name: str, ms: float, window: int = 500) -> None:
        """Record one latency sample; Diagnostics carries `<name>.p50/.p99/.max/.last` of the last `window`."""
        self._observe_latencies({name: ms}, window)

    def _observe_latencies(self, samples: Mapping[str, float], window: int = 500) -> None:
        """`observe_latency` for each (name, ms), under one hold of the lock (a received message has four)."""
        with self._cond:
            for name, ms in samples.items():
                w = self._latency_windows.get(name)
                if w is None:
                    w = self._latency_windows[name] = deque(maxlen=window)
                w.append(float(ms))

    def skip(self, key: str) -> None:
        """Count a delivered message of `key` that its handler skips for a newer one as dropped (`dropped_by_key`)."""
        with self._cond:
            next(s for s in self._subs if s.key == key).dropped += 1

    def subscription_stats(self) -> dict[str, SubscriptionStats]:
        """Per subscribed key: samples arrived, parked now, dropped (summed over subscriptions of a key)."""
        out: dict[str, SubscriptionStats] = {}
        with self._cond:
            for sub in self._subs:
                o = out.get(sub.key, SubscriptionStats(0, 0, 0))
                out[sub.key] = SubscriptionStats(
                    arrived=o.arrived + sub.arrived, parked=o.parked + sub.parked(), dropped=o.dropped + sub.dropped
                )
        return out

    def diagnostics(self) -> DiagnosticsMsg:
        """A snapshot of the counters, as published on diag(v, service) and answered by status."""
        with self._cond:
            dropped: dict[str, int] = {}
            for s in self._subs:
                dropped[s.key] = dropped.get(s.key, 0) + s.dropped
            latency = dict(self._latency)
            windows = {k: list(w) for k, w in self._latency_windows.items() if w}
            snapshot: dict[str, Any] = dict(  # noqa: C408 — keyword form, the field names read as in the message
                service=self.service, instance=self.instance, pid=self.pid, state=self._state,
                published=self._published, received=sum(self._received.values()),
                rejected=sum(self._rejected.values()), dropped=sum(dropped.values()), errors=self._errors,
                rejected_by_key=dict(self._rejected), dropped_by_key=dropped, rates_hz=dict(self._rates),
                notes=list(self._notes), ready=self._inputs_ready,
            )
        for name, values in windows.items():
            p50, p99 = np.percentile(values, [50, 99])
            latency.update({f"{name}.p50": float(p50), f"{name}.p99": float(p99),
                            f"{name}.max": max(values), f"{name}.last": values[-1]})
        header = Header(stamp_ns=time.time_ns(), seq=0, source=self.service, cycle=0, run=self.run_id)
        return DiagnosticsMsg(header=header, latency_ms=latency, **snapshot)

    def _update_rates(self) -> None:
        now = time.monotonic()
        with self._cond:
            arrived: dict[str, int] = {}
            for s in self._subs:
                arrived[s.key] = arrived.get(s.key, 0) + s.arrived
            for key, n in arrived.items():
                n0, t0 = self._rate_base.get(key, (0, now))
                if now > t0:
                    self._rates[key] = (n - n0) / (now - t0)
                self._rate_base[key] = (n, now)

    def publish_diagnostics(self) -> DiagnosticsMsg:
        """Publish one Diagnostics now (the 1 Hz timer calls this)."""
        self._update_rates()
        return self._diag_pub.put(self.diagnostics())

    def _diag_loop(self) -> None:
        while not self._stop.wait_set(self._diag_period):  # no 50 ms polling: close() sets it
            try:
                self.publish_diagnostics()
            except Exception as err:  # noqa: BLE001 — a closing session must not kill the process with a traceback
                if not self._closing:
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
                _quietly(self._token.undeclare)
            with self._cond:
                self._closing = True
                dropped = [t for t in self._ready if isinstance(t, _Job)]
                self._ready.clear()
                self._cond.notify_all()
            for job in dropped:  # an admin query left unanswered is dropped: final for its caller at once
                job.cancel()
            me = threading.current_thread()
            for t in (self._diag_thread, getattr(self, "_worker", None)):
                if t is not None and t is not me:
                    t.join(timeout=5.0)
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
                _quietly(ent.undeclare)
        finally:
            _quietly(self.session.close)

