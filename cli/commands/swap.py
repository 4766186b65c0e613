"""`fcp swap decision POLICY [--replace]`: switch the decision policy live, or hand over to a new governor.

Without --replace: a query on admin(v, "decision", "policy") with policy=POLICY; every running
governor switches from its next cycle and replies with its old and new policy.
With --replace: ask the running supervisor (`fcp run`/`fcp up`; the admin query
admin(v, "supervisor", "spawn")) to start `python -m services.decision --policy POLICY` under its
supervision — restarted like the other services, ended with the run. Where no supervisor answers
(hand-started `fcp service`s) the new process is started detached, on purpose and said so: it
outlives this command. Then wait until it publishes partitions (the hand-over protocol of
services/decision/node.py makes it take over with a higher epoch and the old governor step
down), then stop the old governor with a shutdown query (SIGTERM to its pid if that fails).
"""

from __future__ import annotations

import argparse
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
from pathlib import Path

from cli.commands import UsageError
from common import topics
from common.codec import DecodeError, decode
from common.messages import PartitionMsg
from common.transport import TransportError, ZenohSettings, add_zenoh_args, list_alive, open_session, query_admin

SERVICE = "decision"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("swap", help="switch the decision policy live, or hand over to a new governor process")
    p.add_argument("service", choices=(SERVICE,), help="the service to swap (decision)")
    p.add_argument("policy", help="decision policy: cost, risk, hysteresis")
    p.add_argument("--replace", action="store_true",
                   help="start a new governor process with POLICY, hand over to it and stop the old one")
    p.add_argument("--log", type=Path, metavar="FILE",
                   help="--replace without a supervisor: the new process's log (default: a temp file)")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S", help="give up after this long [s]")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_zenoh_args(p)
    p.set_defaults(run=run_swap)


def _states(session, ns: str, timeout: float = 2.0, policy: str | None = None) -> tuple[list[dict], list[str]]:
    """Replies of every governor to the policy admin (switching to `policy` when given): (ok, errors)."""
    key = topics.admin(ns, SERVICE, "policy")
    ok, errors = [], []
    for reply in query_admin(session, key, parameters={"policy": policy} if policy else None, timeout=timeout):
        if reply.ok is not None:
            try:
                ok.append(json.loads(reply.ok.payload.to_bytes()))
            except ValueError:
                errors.append("unreadable reply")
        else:
            errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
    return sorted(ok, key=lambda s: str(s.get("instance"))), errors


def _active(states: list[dict]) -> dict | None:
    active = [s for s in states if s.get("role") == "active"]
    return max(active, key=lambda s: (int(s.get("epoch", 0)), str(s.get("instance")))) if active else None


def run_swap(args: argparse.Namespace) -> int:
    try:
        settings = ZenohSettings.from_args(args)
    except ValueError as err:
        raise UsageError(str(err).splitlines()[0]) from None
    try:
        session = open_session(settings)
    except TransportError as err:
        raise UsageError(str(err)) from None
    try:
        result = _replace(session, settings, args) if args.replace else _switch(session, settings.namespace, args)
    finally:
        session.close()
    if args.json:
        print(json.dumps(result))
    return 0


def _switch(session, ns: str, args: argparse.Namespace) -> dict:
    ok, errors = _states(session, ns, timeout=min(args.timeout, 5.0), policy=args.policy)
    if not ok:
        raise UsageError(errors[0] if errors else f"no decision governor answered in namespace {ns}")
    if not args.json:
        for s in ok:
            print(f"decision {s['instance']} ({s['role']}, epoch {s['epoch']}): {s['old']} → {s['new']}")
    active = _active(ok) or ok[0]
    return {"service": SERVICE, "replace": False, "policy": args.policy, "old": active["old"], "new": active["new"],
            "instances": ok}


def _zenoh_flags(args: argparse.Namespace, settings: ZenohSettings) -> list[str]:
    flags = ["--namespace", settings.namespace]
    if args.mode:
        flags += ["--mode", args.mode]
    for ep in args.connect or ():
        flags += ["--connect", ep]
    for ep in args.listen or ():
        flags += ["--listen", ep]
    if args.zenoh_config:
        flags += ["--zenoh-config", str(args.zenoh_config)]
    if settings.run_id:
        flags += ["--run-id", settings.run_id]
    return flags


def _progress(text: str, args: argparse.Namespace) -> None:
    if not args.json:
        print(text, file=sys.stderr, flush=True)


def _replace(session, settings: ZenohSettings, args: argparse.Namespace) -> dict:
    ns = settings.namespace
    deadline = time.monotonic() + args.timeout
    before, _ = _states(session, ns)
    old = _active(before)
    instance = f"{topics.sanitize_chunk(socket.gethostname())}-dg-{secrets.token_hex(3)}"
    seen: dict[str, int] = {}  # governor → epoch of its newest partition
    lock = threading.Lock()

    def on_partition(sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), PartitionMsg)
        except DecodeError:
            return
        with lock:
            seen[msg.governor] = msg.epoch

    sub = session.declare_subscriber(topics.partition(ns), on_partition)
    proc = None
    spawned = _spawn_supervised(session, ns, instance, ["--policy", args.policy, "--instance", instance])
    if spawned is not None:
        pid, log = int(spawned["pid"]), Path(spawned["log"]) if spawned.get("log") else None
        _progress(f"the supervisor started governor {instance} (pid {pid}, policy {args.policy}); "
                  f"log {log or 'none'}", args)
    else:
        log = args.log or Path(tempfile.gettempdir()) / f"fcp-decision-{instance}.log"
        cmd = [sys.executable, "-m", f"services.{SERVICE}", "--policy", args.policy, "--instance", instance,
               *_zenoh_flags(args, settings)]
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        with open(log, "ab") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                    start_new_session=True)
        pid = proc.pid
        print(f"fcp swap: no supervisor answered in namespace {ns}: started governor {instance} detached "
              f"(pid {pid}, policy {args.policy}); it outlives this command; log {log}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    try:
        new = _await_publishing(session, ns, instance, proc, seen, lock, deadline, log)
        took_over = time.monotonic() - t0
        _progress(f"{instance} governs at epoch {new['epoch']}", args)
        stopped = _stop_old(session, ns, old, deadline, args) if old else None
    finally:
        sub.undeclare()
    if not args.json:
        print(f"decision: {'none' if old is None else old['instance'] + ' (' + str(old['policy']) + ')'} → "
              f"{instance} ({new['policy']}, epoch {new['epoch']}); old governor: {stopped or 'none'}")
    return {"service": SERVICE, "replace": True, "policy": args.policy,
            "old": None if old is None else {k: old.get(k) for k in ("instance", "policy", "epoch", "pid")},
            "new": {"instance": instance, "policy": new["policy"], "epoch": new["epoch"], "pid": pid,
                    "log": None if log is None else str(log), "supervised": proc is None},
            "take_over_s": round(took_over, 3), "old_stopped": stopped}


def _spawn_supervised(session, ns: str, instance: str, service_args: list[str]) -> dict | None:
    """The supervisor's reply {key, pid, log} once it started the governor; None when no supervisor answers."""
    body = json.dumps({"service": SERVICE, "label": instance, "args": service_args}).encode()
    for reply in query_admin(session, topics.admin(ns, "supervisor", "spawn"), payload=body, timeout=10.0):
        if reply.ok is None:
            raise UsageError(f"the supervisor refused: {reply.err.payload.to_bytes().decode(errors='replace')}")
        return json.loads(reply.ok.payload.to_bytes())
    return None


def _await_publishing(session, ns, instance, proc, seen, lock, deadline, log) -> dict:
    """The new governor's state once it publishes (or governs with no scenes to decide on). `proc`: the
    detached process (None: the supervisor's, which restarts it if it dies)."""
    quiet_since = time.monotonic()
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
            raise UsageError(f"the new governor exited with {proc.returncode}: {' '.join(tail) or 'no output'}")
        with lock:
            published = instance in seen
            anyone = bool(seen)
        states, _ = _states(session, ns, timeout=1.0)
        mine = next((s for s in states if s.get("instance") == instance), None)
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


def _stop_old(session, ns: str, old: dict, deadline: float, args: argparse.Namespace) -> str:
    """Stop the old governor once it stepped down: a shutdown query, SIGTERM to its pid as the fallback."""
    name = old["instance"]
    while time.monotonic() < deadline:
        states, _ = _states(session, ns, timeout=1.0)
        mine = next((s for s in states if s.get("instance") == name), None)
        if mine is None:
            return "gone"
        if mine.get("role") != "active":
            break
        time.sleep(0.05)
    else:
        raise UsageError(f"the old governor {name} did not step down within the timeout")
    how = "shutdown"
    replies = query_admin(session, topics.admin(ns, SERVICE, "shutdown"), parameters={"instance": name}, timeout=2.0)
    if not any(r.ok is not None and json.loads(r.ok.payload.to_bytes()).get("stopping") for r in replies):
        how = "sigterm"
        try:
            os.kill(int(old["pid"]), signal.SIGTERM)
        except (OSError, KeyError, TypeError, ValueError) as err:
            raise UsageError(f"could not stop the old governor {name}: {err}") from None
    while time.monotonic() < deadline:
        if not any(a.service == SERVICE and a.instance == name for a in list_alive(session, ns, timeout=0.5)):
            _progress(f"stopped the old governor {name} ({how})", args)
            return how
        time.sleep(0.05)
    raise UsageError(f"the old governor {name} is still alive after {how}")
