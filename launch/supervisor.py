"""Start every service as its own process on one Zenoh router and keep them running.

The supervisor holds the router-mode session (`tcp/127.0.0.1:7447` by default) the services
connect to as clients, restarts a service that dies (a clean exit, code 0, is not restarted:
a decision governor that handed over to a replacement exits so), and on stop sends SIGTERM, then SIGKILL
after a grace period, so no process outlives it; a service also ends when the supervisor is killed
(a parent-death signal, services/node_common.die_with_parent).

Each supervisor is one run with a run id (`run_id`, new by default): its services get it in $FCP_RUN_ID,
stamp it on every message and reject messages of another run (common/transport ServiceRuntime), so a
process left from another run on the same router changes nothing here; `launch/procs.py` finds every
process of a run by that variable.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import zenoh

from common import topics
from common.transport import RUN_ENV, ZenohSettings, foreign_query, list_alive, open_router, open_session, query_status
from nodekit.serving import PARENT_ENV

log = logging.getLogger("fcp.supervisor")

#: Start order: the consumers first, the vehicle bridge (the clock) last.
PIPELINE = ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge")
RECORDER = "recorder"
#: Every service `fcp service NAME` runs.
SERVICES = (*PIPELINE, RECORDER)


STOP_GRACE = 10.0
"""[s] a stopped service's time to exit before SIGKILL: its last Diagnostics (the run's final counters) are
sent on the way out, and a loaded 2-core machine has taken over 5 s to end six services at once."""


def new_run_id() -> str:
    """A run id: the UTC start time and 6 random hex digits, e.g. 20261218-141000-3fa9c2 (a key chunk)."""
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"


@dataclass
class ServiceSpec:
    """One supervised service process: `python -m services.<name> <args>`."""

    name: str
    args: list[str] = field(default_factory=list)
    #: Started (and live) before the other services and stopped after them: the recorder, so it
    #: misses nothing.
    first: bool = False
    restart: bool = True  # False for the recorder: a restart would start its file anew
    label: str = ""  # tells a second process of the same service apart (a replacement governor)

    @property
    def key(self) -> str:
        """The process's name in `pids()`, `restarts()` and the logs: the service, or service-label."""
        return f"{self.name}-{self.label}" if self.label else self.name


@dataclass
class _Proc:
    spec: ServiceSpec
    popen: subprocess.Popen[bytes]
    started: float
    restarts: int = 0


class Supervisor:
    """Runs the services of one vehicle namespace; use as a context manager."""

    def __init__(self, specs: Sequence[ServiceSpec], endpoint: str = "tcp/127.0.0.1:7447",
                 namespace: str = "ego", log_dir: Path | None = None, restart: bool = True,
                 own_router: bool = True, run_id: str | None = None):
        self.specs = list(specs)
        self.run_id = topics.chunk(run_id, "run id") if run_id else new_run_id()
        self.endpoint = endpoint
        self.namespace = namespace
        self.log_dir = log_dir
        self.restart = restart
        self.own_router = own_router
        self.procs: dict[str, _Proc] = {}
        self._router: zenoh.Session | None = None
        self._session: zenoh.Session | None = None
        self._stopping = threading.Event()
        self._terminated: set[str] = set()  # stopped on purpose: not restarted
        self._monitor: threading.Thread | None = None
        self._lock = threading.Lock()
        self._requests: list[tuple[zenoh.Query, ServiceSpec]] = []  # spawn queries, for the monitor thread
        self._spawn_queryable: zenoh.Queryable[None] | None = None

    # -- lifecycle -------------------------------------------------------------------
    def __enter__(self) -> Self:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def settings(self) -> ZenohSettings:
        return ZenohSettings(mode="client", connect=(self.endpoint,), namespace=self.namespace, run_id=self.run_id)

    def start(self) -> None:
        if self.own_router:
            self._router = open_router([self.endpoint])
        self._session = session = open_session(self.settings)
        self._spawn_queryable = session.declare_queryable(topics.admin(self.namespace, "supervisor", "spawn"),
                                                          self._on_spawn)
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        firsts = [s for s in self.specs if s.first]
        for spec in firsts:
            self._spawn(spec)
        if firsts and not self.wait_alive([s.name for s in firsts], timeout=30.0):
            raise RuntimeError(f"{', '.join(s.name for s in firsts)} did not come up"
                               + (f"; see the logs in {self.log_dir}" if self.log_dir else ""))
        for spec in self.specs:
            if not spec.first:
                self._spawn(spec)
        self._monitor = threading.Thread(target=self._watch, name="supervisor", daemon=True)
        self._monitor.start()

    def _command(self, spec: ServiceSpec) -> list[str]:
        return [sys.executable, "-m", f"services.{spec.name}", "--connect", self.endpoint,
                "--namespace", self.namespace, *spec.args]

    def _spawn(self, spec: ServiceSpec, restarts: int = 0) -> subprocess.Popen[bytes]:
        out = open(self.log_dir / f"{spec.key}.log", "ab") if self.log_dir else None  # noqa: SIM115 — the child's
        # PARENT_ENV: the child ends when this process dies (nodekit.serving.die_with_parent); spawned from
        # the thread that lives as long as the supervisor (PR_SET_PDEATHSIG follows the spawning thread)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1",
                   **{PARENT_ENV: str(os.getpid()), RUN_ENV: self.run_id})
        popen = subprocess.Popen(self._command(spec), stdout=subprocess.DEVNULL if out is None else out,
                                 stderr=subprocess.STDOUT, env=env, start_new_session=True)
        if out is not None:
            out.close()
        with self._lock:
            self.procs[spec.key] = _Proc(spec, popen, time.monotonic(), restarts)
        log.info("started %s (pid %d)", spec.key, popen.pid)
        return popen

    def _on_spawn(self, query: zenoh.Query) -> None:
        """Admin `spawn` (Zenoh thread): payload {"service", "label", "args"}; the monitor thread starts the
        process under supervision (restart policy included) and replies {"key", "pid", "log"}. A request
        of another run (its `run` parameter, `query_admin`'s run_id) is refused: it starts nothing here."""
        why = foreign_query(query, self.run_id)
        if why is not None:
            query.reply_err(why.encode())
            query.drop()
            return
        try:
            req = json.loads(query.payload.to_bytes() if query.payload is not None else b"")
            spec = ServiceSpec(str(req["service"]), [str(a) for a in req.get("args", [])],
                               label=topics.chunk(str(req["label"]), "label"))
            if spec.name not in SERVICES:
                raise ValueError(f"unknown service {spec.name!r}")
        except (ValueError, KeyError, TypeError) as err:
            query.reply_err(f"bad spawn request: {err}".encode())
            query.drop()
            return
        with self._lock:
            self._requests.append((query, spec))

    def _serve_requests(self) -> None:
        """Spawn requests, on the monitor thread: the child's parent-death signal follows the spawning thread."""
        with self._lock:
            requests, self._requests = self._requests, []
        for query, spec in requests:
            try:
                popen = self._spawn(spec)
                body = {"key": spec.key, "pid": popen.pid,
                        "log": str(self.log_dir / f"{spec.key}.log") if self.log_dir else None}
                query.reply(topics.admin(self.namespace, "supervisor", "spawn"), json.dumps(body).encode())
            except Exception as err:  # noqa: BLE001 — the requester gets the reason
                query.reply_err(f"{type(err).__name__}: {err}".encode())
            finally:
                query.drop()

    def _watch(self) -> None:
        while not self._stopping.wait(0.1):
            self._serve_requests()
            with self._lock:
                dead = [p for p in self.procs.values() if p.popen.poll() is not None]
            for p in dead:
                if self._stopping.is_set():
                    return
                code = p.popen.returncode
                if not self.restart or code == 0:  # a clean exit is deliberate (e.g. a governor that handed over)
                    continue
                if not p.spec.restart or p.spec.key in self._terminated:
                    continue
                # back off when a service dies right after starting (bad config), at most 5 s
                delay = min(5.0, 0.2 * 2 ** min(p.restarts, 5)) if time.monotonic() - p.started < 2.0 else 0.0
                log.warning("%s exited with %s; restarting in %.1f s", p.spec.name, code, delay)
                if self._stopping.wait(delay):
                    return
                self._spawn(p.spec, p.restarts + 1)

    def wait_alive(self, names: Sequence[str] | None = None, timeout: float = 60.0) -> bool:
        """Block until every named service has a liveliness token (all when None)."""
        want = set(names or [s.name for s in self.specs])
        deadline = time.monotonic() + timeout
        session = self.session
        while time.monotonic() < deadline:
            # alive (a liveliness token) and of this run (its status says so): not a leftover of another run
            ours = {(d.service, d.instance) for d in query_status(session, self.namespace, timeout=0.5)
                    if d.header.run == self.run_id}
            alive = {a.service for a in list_alive(session, self.namespace, timeout=0.5)
                     if (a.service, a.instance) in ours}
            if want <= alive:
                return True
            dead = [n for n in want if n in self.procs and self.procs[n].popen.poll() is not None
                    and not self.restart]
            if dead:
                return False
            time.sleep(0.1)
        return False

    def exit_code(self, key: str) -> int | None:
        """The exit code of process `key` when it has ended and is not being restarted; None while it runs."""
        with self._lock:
            p = self.procs.get(key)
            if p is None:
                return None
            code = p.popen.poll()
            if code is None or (self.restart and p.spec.restart and code != 0):
                return None
            return code

    def pids(self) -> dict[str, int]:
        with self._lock:
            return {n: p.popen.pid for n, p in self.procs.items()}

    def restarts(self) -> dict[str, int]:
        with self._lock:
            return {n: p.restarts for n, p in self.procs.items()}

    @property
    def session(self) -> zenoh.Session:
        """The supervisor's client session on the router, from `start` to `stop`."""
        if self._session is None:
            raise RuntimeError("the supervisor is not running")
        return self._session

    def terminate(self, names: Sequence[str], grace: float = STOP_GRACE) -> None:
        """Stop the named services (SIGTERM, SIGKILL after `grace` [s]) and wait for them; no restart."""
        with self._lock:  # a service's name covers its labelled processes too (a replacement governor)
            procs = [p for n, p in self.procs.items() if n in names or p.spec.name in names]
            self._terminated.update(p.spec.key for p in procs)
        self._end(procs, grace)

    def stop(self, grace: float = STOP_GRACE) -> None:
        """Stop every service (the recorder last) and close the sessions. SIGINT and SIGTERM are held off
        meanwhile (on the main thread): a second Ctrl-C must not cut the stop short and orphan a service."""
        held = {}
        if threading.current_thread() is threading.main_thread():
            held = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            self._stop(grace)
        finally:
            for sig, handler in held.items():
                signal.signal(sig, handler)

    def _stop(self, grace: float) -> None:
        self._stopping.set()
        if self._monitor:
            self._monitor.join(timeout=2.0)
        with self._lock:
            procs = list(self.procs.values())
        self._end([p for p in procs if not p.spec.first], grace)
        self._end([p for p in procs if p.spec.first], grace)
        for s in (self._session, self._router):
            if s is not None:
                try:
                    s.close()
                except Exception:  # noqa: BLE001, S110 — closing at exit must not mask the real error
                    pass
        self._session = self._router = None

    def _end(self, procs: Sequence[_Proc], grace: float) -> None:
        for p in procs:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in procs:
            try:
                p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM; killing", p.spec.name)
                os.killpg(p.popen.pid, signal.SIGKILL)
                p.popen.wait()
