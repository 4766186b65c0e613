"""Live decision swaps, what `fcp swap` and `fcp bench swap` run: a policy switch, or a hand-over to a new
governor process.

A policy switch is a query on admin(v, "decision", "policy") with policy=POLICY; every running governor
switches from its next cycle and replies with its old and new policy.
A hand-over asks the running supervisor (`fcp run`/`fcp up`; the admin query admin(v, "supervisor",
"spawn")) to start `python -m services.decision --policy POLICY` under its supervision — restarted like
the other services, ended with the run. Where no supervisor answers (hand-started `fcp service`s) the new
process is started detached, on purpose and said so: it outlives the command. Then it waits until the new
governor publishes partitions (the hand-over protocol of services/decision/handover.py makes it take over
with a higher epoch and the old governor step down), then stops the old governor with a shutdown query
(SIGTERM to its pid if that fails).
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from common import topics
from common.codec import DecodeError, decode
from common.messages import PartitionMsg
from common.transport import ZenohSettings, list_alive, query_admin
from common.usage import UsageError
from remote.sim_clock import held

SERVICE = "decision"
Say = Callable[[str], None]


def _quiet(_: str) -> None:
    return None


def governor_states(session: zenoh.Session, ns: str, timeout: float = 2.0, policy: str | None = None,
                    run_id: str = "") -> tuple[list[dict[str, Any]], list[str]]:
    """Replies of every governor of run `run_id` ('': of any run) to the policy admin (switching to `policy`
    when given): (ok, errors). A governor of another run answers with an error and changes nothing.

    The query ends once every governor holding a liveliness token has answered: a governor that just
    died (a hand-over's old one) may still be routed to for a while, and would hold it to `timeout`."""
    key = topics.admin(ns, SERVICE, "policy")
    ok: list[dict[str, Any]] = []
    errors: list[str] = []
    for reply in query_admin(session, key, parameters={"policy": policy} if policy else None, timeout=timeout,
                             run_id=run_id, expect=_alive_governors(session, ns, timeout)):
        result = reply.result
        if isinstance(result, zenoh.ReplyError):
            errors.append(result.payload.to_bytes().decode(errors="replace"))
            continue
        try:
            ok.append(json.loads(result.payload.to_bytes()))
        except ValueError:
            errors.append("unreadable reply")
    return sorted(ok, key=lambda s: str(s.get("instance"))), errors


def _alive_governors(session: zenoh.Session, ns: str, timeout: float) -> int | None:
    """How many governors hold a liveliness token (of any run: another run's answers too, with an error);
    None when none does, so that a query waits out its timeout for one that is coming up."""
    return sum(a.service == SERVICE for a in list_alive(session, ns, timeout=min(timeout, 1.0))) or None


def active_governor(states: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The state of the governor that decides now: the active one of the highest epoch."""
    active = [s for s in states if s.get("role") == "active"]
    return max(active, key=lambda s: (int(s.get("epoch", 0)), str(s.get("instance")))) if active else None


def switch_policy(session: zenoh.Session, ns: str, policy: str, timeout: float = 5.0, run_id: str = ""
                  ) -> dict[str, Any]:
    """Every governor of run `run_id` ('': of any run) switches to `policy` (under the sim clock with the clock
    paused between two cycles: remote.sim_clock.held): {"service", "replace", "policy", "old", "new",
    "instances"}."""
    with held(session, ns, run_id):
        ok, errors = governor_states(session, ns, timeout=min(timeout, 5.0), policy=policy, run_id=run_id)
    if not ok:
        raise UsageError(errors[0] if errors else f"no decision governor answered in namespace {ns}")
    active = active_governor(ok) or ok[0]
    return {"service": SERVICE, "replace": False, "policy": policy, "old": active["old"], "new": active["new"],
            "instances": ok}


def zenoh_flags(settings: ZenohSettings) -> list[str]:
    """The flags that put a new process where `settings` are (its run id included)."""
    flags = ["--namespace", settings.namespace]
    if settings.mode:
        flags += ["--mode", settings.mode]
    for ep in settings.connect:
        flags += ["--connect", ep]
    for ep in settings.listen:
        flags += ["--listen", ep]
    if settings.config_file:
        flags += ["--zenoh-config", str(settings.config_file)]
    if settings.run_id:
        flags += ["--run-id", settings.run_id]
    return flags


def replace_governor(session: zenoh.Session, settings: ZenohSettings, policy: str, timeout: float = 30.0,
                     log: Path | None = None, progress: Say = _quiet, notice: Say = _quiet) -> dict[str, Any]:
    """Hand over to a new governor process with `policy` and stop the old one (under the sim clock with the clock
    paused between two cycles: remote.sim_clock.held). `progress` gets the steps, `notice` what must always be
    said (a detached process). The result: {"service", "replace", "policy", "old", "new": {instance, policy,
    epoch, pid, log, supervised}, "take_over_s", "old_stopped"}."""
    with held(session, settings.namespace, settings.run_id):
        return _replace_governor(session, settings, policy, timeout, log, progress, notice)


def _replace_governor(session: zenoh.Session, settings: ZenohSettings, policy: str, timeout: float,
                      log: Path | None, progress: Say, notice: Say) -> dict[str, Any]:
    ns = settings.namespace
    deadline = time.monotonic() + timeout
    run = settings.run_id
    before, _ = governor_states(session, ns, run_id=run)
    old = active_governor(before)
    instance = f"{topics.sanitize_chunk(socket.gethostname())}-dg-{secrets.token_hex(3)}"
    seen: dict[str, int] = {}  # governor → epoch of its newest partition
    lock = threading.Lock()

    def on_partition(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), PartitionMsg)
        except DecodeError:
            return
        if run and msg.header.run != run:
            return  # another run's governor
        with lock:
            seen[msg.governor] = msg.epoch

    sub = session.declare_subscriber(topics.partition(ns), on_partition)
    proc = None
    try:
        spawned = _spawn_supervised(session, ns, run, instance, ["--policy", policy, "--instance", instance])
        if spawned is not None:
            pid, log = int(spawned["pid"]), Path(spawned["log"]) if spawned.get("log") else None
            progress(f"the supervisor started governor {instance} (pid {pid}, policy {policy}); log {log or 'none'}")
        else:
            log = log or Path(tempfile.gettempdir()) / f"fcp-decision-{instance}.log"
            cmd = [sys.executable, "-m", f"services.{SERVICE}", "--policy", policy, "--instance", instance,
                   *zenoh_flags(settings)]
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
            with open(log, "ab") as out:
                proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        env=env, start_new_session=True)
            pid = proc.pid
            notice(f"fcp swap: no supervisor answered in namespace {ns}: started governor {instance} detached "
                   f"(pid {pid}, policy {policy}); it outlives this command; log {log}")
        t0 = time.monotonic()
        new = _await_publishing(session, ns, run, instance, proc, seen, lock, deadline, log)
        took_over = time.monotonic() - t0
        progress(f"{instance} governs at epoch {new['epoch']}")
        stopped = _stop_old(session, ns, run, old, deadline, progress) if old else None
    finally:
        sub.undeclare()
    return {"service": SERVICE, "replace": True, "policy": policy,
            "old": None if old is None else {k: old.get(k) for k in ("instance", "policy", "epoch", "pid")},
            "new": {"instance": instance, "policy": new["policy"], "epoch": new["epoch"], "pid": pid,
                    "log": None if log is None else str(log), "supervised": proc is None},
            "take_over_s": round(took_over, 3), "old_stopped": stopped}


def _spawn_supervised(session: zenoh.Session, ns: str, run: str, instance: str,
                      service_args: list[str]) -> dict[str, Any] | None:
    """The supervisor's reply {key, pid, log} once it started the governor; None when no supervisor answers.
    A supervisor of another run refuses (an error reply); that is final only when no other one answers."""
    body = json.dumps({"service": SERVICE, "label": instance, "args": service_args}).encode()
    refusals: list[str] = []
    for reply in query_admin(session, topics.admin(ns, "supervisor", "spawn"), payload=body, timeout=10.0,
                             run_id=run):
        result = reply.result
        if isinstance(result, zenoh.ReplyError):
            refusals.append(result.payload.to_bytes().decode(errors="replace"))
            continue
        spawned: dict[str, Any] = json.loads(result.payload.to_bytes())
        return spawned
    if refusals:
        raise UsageError(f"the supervisor refused: {refusals[0]}")
    return None


def _await_publishing(session: zenoh.Session, ns: str, run: str, instance: str, proc: subprocess.Popen[bytes] | None,
                      seen: dict[str, int], lock: threading.Lock, deadline: float, log: Path | None) -> dict[str, Any]:
    """The new governor's state once it publishes (or governs with no scenes to decide on). `proc`: the
    detached process (None: the supervisor's, which restarts it if it dies)."""
    quiet_since = time.monotonic()
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log and log.exists() else []
            raise UsageError(f"the new governor exited with {proc.returncode}: {' '.join(tail) or 'no output'}")
        with lock:
            published = instance in seen
            anyone = bool(seen)
        states, _ = governor_states(session, ns, timeout=1.0, run_id=run)
        mine: dict[str, Any] | None = next((s for s in states if s.get("instance") == instance), None)
        if mine and mine.get("role") == "active":
            if published:
                return mine
            if anyone:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since > 1.0:
                return mine  # no perception: nothing to publish, but it governs
        time.sleep(0.05)
    if proc is not None:
        proc.terminate()
    raise UsageError(f"the new governor {instance} did not take over within the timeout; see {log}")


def _stop_old(session: zenoh.Session, ns: str, run: str, old: dict[str, Any], deadline: float, progress: Say) -> str:
    """Stop the old governor once it stepped down: a shutdown query, SIGTERM to its pid as the fallback."""
    name = old["instance"]
    while time.monotonic() < deadline:
        states, _ = governor_states(session, ns, timeout=1.0, run_id=run)
        mine = next((s for s in states if s.get("instance") == name), None)
        if mine is None:
            return "gone"
        if mine.get("role") != "active":
            break
        time.sleep(0.05)
    else:
        raise UsageError(f"the old governor {name} did not step down within the timeout")
    how = "shutdown"
    replies = query_admin(session, topics.admin(ns, SERVICE, "shutdown"), parameters={"instance": name}, timeout=2.0,
                          run_id=run, expect=_alive_governors(session, ns, 1.0))
    if not any(r.ok is not None and json.loads(r.ok.payload.to_bytes()).get("stopping") for r in replies):
        how = "sigterm"
        try:
            os.kill(int(old["pid"]), signal.SIGTERM)
        except (OSError, KeyError, TypeError, ValueError) as err:
            raise UsageError(f"could not stop the old governor {name}: {err}") from None
    while time.monotonic() < deadline:
        if not any(a.service == SERVICE and a.instance == name for a in list_alive(session, ns, timeout=0.5)):
            progress(f"stopped the old governor {name} ({how})")
            return how
        time.sleep(0.05)
    raise UsageError(f"the old governor {name} is still alive after {how}")
