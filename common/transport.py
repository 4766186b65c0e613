"""Zenoh sessions from shared flags, and the runtime every service node runs on.

`ServiceRuntime` owns one session for one service instance: typed publishers that stamp
headers, subscribers whose Zenoh callbacks only park the raw sample and wake a single worker
thread (which decodes, validates, counts and calls the node), a liveliness token, 1 Hz
Diagnostics and the admin queryables. Nothing blocks in a Zenoh callback, and every handler
of a node runs on that one worker thread, so a node needs no locks of its own.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Literal, Self, TypeVar

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

from common import topics
from common.codec import ENCODING, DecodeError, decode, encode
from common.messages import DiagnosticsMsg, Header

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
_ENDPOINT = re.compile(r"[a-z][a-z0-9+]*/\S+")

M = TypeVar("M", bound=BaseModel)


class TransportError(RuntimeError):
    """A Zenoh session that cannot be opened; str() is a one-line reason."""


# -- settings and sessions -------------------------------------------------------------
class ZenohSettings(BaseModel):
    """Where and how a process joins the Zenoh network (the shared `--mode/--connect/...` flags)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client", "router"] | None = Field(
        None, description="session mode; None: the config file's, else client"
    )
    connect: tuple[str, ...] = Field(
        (), description=f"endpoints to connect to; empty: the config file's, else {DEFAULT_ENDPOINT} (not for a router)"
    )
    listen: tuple[str, ...] = Field(
        (), description=f"endpoints to listen on; empty: the config file's, else {DEFAULT_ENDPOINT} for a router, "
        "tcp/127.0.0.1:0 for a peer, none for a client"
    )
    config_file: Path | None = Field(None, description="Zenoh JSON5 config; the other flags override it")
    namespace: str = Field(topics.DEFAULT_NAMESPACE, description="vehicle namespace <v> of the keys")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, eps: tuple[str, ...]) -> tuple[str, ...]:
        for ep in eps:
            if not _ENDPOINT.fullmatch(ep):
                raise ValueError(f"endpoint {ep!r} is not <protocol>/<address>, e.g. {DEFAULT_ENDPOINT}")
        return eps

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        return topics.chunk(v, "namespace")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        """From the flags `add_zenoh_args` declared."""
        return cls(
            mode=args.mode,
            connect=tuple(args.connect or ()),
            listen=tuple(args.listen or ()),
            config_file=args.zenoh_config,
            namespace=args.namespace,
        )

    def resolved(self) -> ResolvedSettings:
        """Mode and endpoints after defaults: what the flags set; the config file's or ours for the rest."""
        has_file = self.config_file is not None
        mode = self.mode or (None if has_file else "client")
        connect = self.connect or (() if has_file or mode == "router" else (DEFAULT_ENDPOINT,))
        listen = self.listen
        if not listen and not has_file:
            listen = {"router": (DEFAULT_ENDPOINT,), "peer": ("tcp/127.0.0.1:0",)}.get(mode or "", ())
        return ResolvedSettings(mode=mode, connect=connect, listen=listen)

    def zenoh_config(self) -> zenoh.Config:
        """The session config: the file (if any), then the flags; multicast scouting always off."""
        if self.config_file is not None:
            if not self.config_file.is_file():
                raise TransportError(f"zenoh config {self.config_file}: no such file")
            try:
                cfg = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as err:
                raise TransportError(f"zenoh config {self.config_file}: {_first_line(err)}") from None
        else:
            cfg = zenoh.Config()
        r = self.resolved()
        if r.mode:
            cfg.insert_json5("mode", json.dumps(r.mode))
        if r.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(r.connect)))
        if r.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(r.listen)))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        if r.mode == "router" and self.config_file is None:
            # The open delay only serves scouting; a router needs none and would stall 0.5 s.
            cfg.insert_json5("scouting/delay", "0")
        return cfg

    def describe(self) -> str:
        r = self.resolved()
        return " ".join(
            [r.mode or "mode from file"]
            + ([f"connect={','.join(r.connect)}"] if r.connect else [])
            + ([f"listen={','.join(r.listen)}"] if r.listen else [])
            + ([f"config={self.config_file}"] if self.config_file else [])
        )


@dataclass(frozen=True)
class ResolvedSettings:
    mode: str | None  # None: the config file's
    connect: tuple[str, ...]
    listen: tuple[str, ...]


def _first_line(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    text = lines[0] if lines else type(err).__name__
    return re.sub(r"\s+at /\S+$", "", text).strip()[:200]  # drop zenoh's Rust source location


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Declare the shared Zenoh flags; read them back with `ZenohSettings.from_args`."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None, help="session mode (default: client)")
    g.add_argument("--connect", action="append", metavar="EP", default=None,
                   help=f"endpoint to connect to, repeatable (default: {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="EP", default=None, help="endpoint to listen on, repeatable")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE", default=None, help="Zenoh JSON5 config file")
    g.add_argument("--namespace", default=topics.DEFAULT_NAMESPACE, metavar="V",
                   help="vehicle namespace (default: ego)")
    return parser


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """A Zenoh session per `settings`; TransportError with a one-line reason if it cannot open."""
    cfg = settings.zenoh_config()
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as err:
        raise TransportError(f"cannot open zenoh session ({settings.describe()}): {_first_line(err)}") from None


def open_router(listen: Sequence[str] = (DEFAULT_ENDPOINT,), config_file: Path | None = None) -> zenoh.Session:
    """A router-mode session listening on `listen` (what `fcp router` and the supervisor hold)."""
    return open_session(ZenohSettings(mode="router", listen=tuple(listen), config_file=config_file))


def list_alive(
    session: zenoh.Session, namespace: str = topics.DEFAULT_NAMESPACE, timeout: float = 1.0
) -> list[topics.AliveKey]:
    """Every live service instance of `namespace` (liveliness tokens), sorted."""
    found = []
    for reply in session.liveliness().get(topics.alive_all(namespace), timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(topics.parse_alive(str(reply.ok.key_expr)))
            except ValueError:
                continue
    return sorted(set(found), key=lambda a: (a.service, a.instance))


def query_admin(
    session: zenoh.Session, key: str, *, parameters: Mapping[str, str] | None = None,
    payload: bytes | None = None, timeout: float = 1.0,
) -> list[zenoh.Reply]:
    """Every reply to an admin query. Several instances of a service answer on the same key,
    so replies are not consolidated (Zenoh's default would keep only one)."""
    selector = key if not parameters else f"{key}?{';'.join(f'{k}={v}' for k, v in parameters.items())}"
    return list(session.get(selector, timeout=timeout, payload=payload, consolidation=zenoh.ConsolidationMode.NONE))


def query_status(
    session: zenoh.Session, namespace: str = topics.DEFAULT_NAMESPACE, service: str | None = None, timeout: float = 1.0
) -> list[DiagnosticsMsg]:
    """The status (a Diagnostics snapshot) of every instance of `service` (None: of all services)."""
    key = topics.admin_any(namespace, "status") if service is None else topics.admin(namespace, service, "status")
    out = []
    for reply in query_admin(session, key, timeout=timeout):
        if reply.ok is not None:
            try:
                out.append(decode(reply.ok.payload.to_bytes(), DiagnosticsMsg))
            except DecodeError:
                continue
    return sorted(out, key=lambda d: (d.service, d.instance))


# -- the runtime -----------------------------------------------------------------------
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
    """Publishes messages of one type on one key; stamps stamp_ns, seq and source, keeps cycle."""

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
        with self._lock:
            seq = self._seq
            self._seq += 1
        header = msg.header.model_copy(update={"stamp_ns": time.time_ns(), "seq": seq, "source": self._rt.service})
        sent = msg.model_copy(update={"header": header})
        self._zpub.put(encode(sent), encoding=self._encoding)
        if self._counted:
            self._rt._count_published(self.key)
        return sent

    @property
    def matched(self) -> bool:
        """True when at least one subscriber matches the key."""
        return bool(self._zpub.matching_status.matching)


class _Subscription:
    """A subscription's parked samples and counters; the worker drains it."""

    def __init__(self, rt: ServiceRuntime, key: str, deliver: Callable[[Any], None], maxlen: int | None):
        self.key = key
        self._rt = rt
        self._deliver = deliver
        self._latest: dict[str, zenoh.Sample] | None = {} if maxlen is None else None
        self._queue: deque[zenoh.Sample] | None = None if maxlen is None else deque(maxlen=maxlen)
        self.queued = False  # in the runtime's ready queue
        self.arrived = 0
        self.dropped = 0
        self.zsub: zenoh.Subscriber | None = None

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback thread: park the sample, wake the worker, return."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        rt = self._rt
        with rt._cond:
            self.arrived += 1
            if self._latest is not None:
                k = str(sample.key_expr)
                if k in self._latest:
                    self.dropped += 1  # superseded before the worker got to it
                self._latest[k] = sample
            else:
                if len(self._queue) == self._queue.maxlen:
                    self.dropped += 1  # the deque evicts the oldest
                self._queue.append(sample)
            if not self.queued:
                self.queued = True
                rt._ready.append(self)
                rt._cond.notify()

    def parked(self) -> int:
        return len(self._latest) if self._latest is not None else len(self._queue)

    def take(self) -> zenoh.Sample:
        """Worker, under the runtime lock: the next sample; re-queues itself if more are parked."""
        if self._latest is not None:
            sample = self._latest.pop(next(iter(self._latest)))
            more = bool(self._latest)
        else:
            sample = self._queue.popleft()
            more = bool(self._queue)
        if more:
            self._rt._ready.append(self)
        else:
            self.queued = False
        return sample

    def run(self, sample: zenoh.Sample) -> None:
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
    """A one-off piece of work for the worker (admin requests, call_soon)."""

    def __init__(self, fn: Callable[[], None]):
        self.fn = fn

    def take(self) -> None:
        return None

    def run(self, _: None) -> None:
        self.fn()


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
        self.settings = settings
        self.config = config
        self.pid = os.getpid()
        self.log = logger or logging.getLogger(f"fcp.{service}")
        self._diag_period = diag_period

        self._cond = threading.Condition(threading.Lock())
        self._ready: deque[_Subscription | _Job] = deque()
        self._closing = False
        self._closed = False
        self._stop = threading.Event()  # request_stop / close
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
        self._latency: dict[str, float] = {}
        self._latency_windows: dict[str, deque[float]] = {}
        self._rate_base: dict[str, tuple[int, float]] = {}
        self._rates: dict[str, float] = {}

        self.session = open_session(settings)
        try:
            self._worker = threading.Thread(target=self._work, name=f"{service}-worker", daemon=True)
            self._worker.start()
            diag_key = topics.diag(self.namespace, self.service)
            self._diag_pub = self._declare_publisher(diag_key, DiagnosticsMsg, counted=False)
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

    def _declare_publisher(self, key: str, model: type[M], counted: bool, express: bool = False) -> TypedPublisher[M]:
        zpub = self.session.declare_publisher(key, express=express)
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

        def deliver(sample: zenoh.Sample) -> None:
            try:
                msg = parse(sample.payload.to_bytes())
            except DecodeError as err:
                self._reject(key, str(sample.key_expr), err)
                return
            why = fresh.stale(msg)
            if why is not None:
                self._reject(key, str(sample.key_expr), why)
                return
            self._count_received(key)
            self._call(key, on_message, msg)

        return deliver

    def _subscribe(self, key: str, deliver: Callable[[Any], None], maxlen: int | None, stamp: bool = False) -> None:
        sub = _Subscription(self, key, deliver, maxlen)
        with self._cond:
            self._subs.append(sub)
            self._received.setdefault(key, 0)
            self._rejected.setdefault(key, 0)
            self._rate_base.setdefault(key, (0, time.monotonic()))
        callback = sub.on_sample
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
            self._rejected[key] += 1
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
                parameters=dict(query.parameters),
                payload=None if query.payload is None else query.payload.to_bytes(),
            )
            with self._cond:
                if self._closing:
                    return
                self._ready.append(_Job(lambda: self._answer(query, key, handler, req)))
                self._cond.notify()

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
        self._entities.append(self.session.declare_queryable(key, on_query))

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

    # -- diagnostics -------------------------------------------------------------------
    def set_stats(
        self,
        *,
        state: str | None = None,
        latency_ms: Mapping[str, float] | None = None,
        notes: Sequence[str] | None = None,
    ) -> None:
        """Set the free-form parts of the next Diagnostics (latency values replace same-named ones)."""
        with self._cond:
            if state is not None:
                self._state = state
            if latency_ms is not None:
                self._latency.update({k: float(v) for k, v in latency_ms.items()})
            if notes is not None:
                self._notes = list(notes)

    def observe_latency(self, name: str, ms: float, window: int = 500) -> None:
        """Record one latency sample; Diagnostics carries `<name>.p50/.p99/.max/.last` of the last `window`."""
        with self._cond:
            w = self._latency_windows.get(name)
            if w is None:
                w = self._latency_windows[name] = deque(maxlen=window)
            w.append(float(ms))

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
            dropped = {}
            for s in self._subs:
                dropped[s.key] = dropped.get(s.key, 0) + s.dropped
            latency = dict(self._latency)
            windows = {k: list(w) for k, w in self._latency_windows.items() if w}
            snapshot = dict(  # noqa: C408 — keyword form, the field names read as in the message
                service=self.service, instance=self.instance, pid=self.pid, state=self._state,
                published=self._published, received=sum(self._received.values()),
                rejected=sum(self._rejected.values()), dropped=sum(dropped.values()), errors=self._errors,
                rejected_by_key=dict(self._rejected), dropped_by_key=dropped, rates_hz=dict(self._rates),
                notes=list(self._notes),
            )
        for name, values in windows.items():
            p50, p99 = np.percentile(values, [50, 99])
            latency.update({f"{name}.p50": float(p50), f"{name}.p99": float(p99),
                            f"{name}.max": max(values), f"{name}.last": values[-1]})
        header = Header(stamp_ns=time.time_ns(), seq=0, source=self.service, cycle=0)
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
        while not self._stop.wait(self._diag_period):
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
        """Make `spin` return (safe from signal handlers and any thread)."""
        self._stop.set()

    def spin(self, timeout: float | None = None) -> None:
        """Block until `request_stop`, SIGINT/SIGTERM (when called on the main thread) or `timeout` [s]."""
        restore = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                restore[sig] = signal.signal(sig, lambda *_: self.request_stop())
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
                self._ready.clear()
                self._cond.notify_all()
            me = threading.current_thread()
            for t in (self._diag_thread, getattr(self, "_worker", None)):
                if t is not None and t is not me:
                    t.join(timeout=5.0)
            if self._token is not None:
                # The final counters, once nothing publishes any more: a run's report and the
                # recorder (stopped last) see what each service published in all.
                _quietly(self.publish_diagnostics)
            for ent in reversed(self._entities):
                _quietly(ent.undeclare)
        finally:
            _quietly(self.session.close)


def _quietly(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except Exception as err:  # noqa: BLE001 — best effort while closing
        logging.getLogger("fcp.transport").debug("during close: %s", err)


def _positive(n: int) -> int:
    if int(n) < 1:
        raise ValueError(f"maxlen must be ≥ 1, got {n}")
    return int(n)
