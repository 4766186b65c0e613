"""What every service node shares: its flags, `--config` overrides, small input caches and the serve loop.

A node module keeps only its own I/O: which keys it reads, which core it calls, what it publishes.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Any, Generic, NoReturn, TypeVar, cast

from pydantic import BaseModel, ValidationError

from common import heap, strict_json, topics
from common.messages import ReferencePathMsg, Stamped
from common.transport import (
    ServiceRuntime,
    TransportError,
    TypedPublisher,
    ZenohSettings,
    add_zenoh_args,
)

M = TypeVar("M", bound=BaseModel)
T = TypeVar("T")
N = TypeVar("N")  # a service's node object
K = TypeVar("K", bound=Hashable)
CACHE = 16  # cycles of scenes / partitions / early outputs a node keeps


def positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = float(text)
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose error is one line on stderr and exit 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def node_parser(service: str, description: str, config_model: type[BaseModel] | None = None
                ) -> argparse.ArgumentParser:
    """The flags every node takes: Zenoh flags, --instance, and --config FILE when it has a config model."""
    parser = OneLineParser(prog=f"fcp service {service}", description=description)
    add_zenoh_args(parser)
    parser.add_argument("--instance", metavar="ID", default=None, help="instance id (default: <host>-<pid>)")
    if config_model is not None:
        parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                            help=f"JSON of {config_model.__name__}; its fields override the vehicle-scaled defaults")
    return parser


def load_overrides(path: Path | None, model: type[BaseModel]) -> dict[str, object]:
    """The fields a `--config` JSON file sets (validated against `model`); {} without a file."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"--config {path}: invalid JSON at line {err.lineno}: {err.msg}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"--config {path}: not UTF-8 text (byte {err.start})") from None
    except RecursionError:
        raise ValueError(f"--config {path}: invalid JSON: nested too deeply") from None
    except OSError as err:
        raise ValueError(f"--config {path}: cannot read ({err.strerror or err})") from None
    bad = _non_finite(data)
    if bad is not None:  # JSON's NaN/Infinity pass a float field's gt/ge bounds in one direction
        raise ValueError(f"--config {path}: {bad or 'file'}: NaN and Infinity are not numbers")
    try:
        return model.model_validate(data).model_dump(exclude_unset=True)
    except ValidationError as err:
        why = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}" for e in err.errors())
        raise ValueError(f"--config {path}: {why}".replace("\n", " ")) from None


def _non_finite(value: object, where: str = "") -> str | None:
    """The dotted location of the first NaN or ±Infinity inside a decoded JSON value, None if there is none."""
    if isinstance(value, float) and not math.isfinite(value):
        return where
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        found = _non_finite(v, f"{where}.{k}" if where else str(k))
        if found is not None:
            return found
    return None


def with_overrides(base: M, overrides: dict[str, object]) -> M:
    """`base` (the vehicle-scaled defaults) with the fields a --config file set."""
    return type(base).model_validate({**base.model_dump(), **overrides})


def remember(cache: dict[K, T], key: K, value: T, size: int = CACHE) -> None:
    """Insert, dropping the oldest entries beyond `size` (dicts keep insertion order)."""
    cache.pop(key, None)
    cache[key] = value
    while len(cache) > size:
        cache.pop(next(iter(cache)))


def query_route(rt: ServiceRuntime, deliver: Callable[[ReferencePathMsg], None]) -> None:
    """Ask the bridge's route queryable once, off the worker thread (a node may start after it published)."""

    def run() -> None:
        msg = rt.query_latest(topics.reference(rt.namespace), ReferencePathMsg)
        if msg is not None:
            rt.call_soon(lambda: deliver(msg))

    threading.Thread(target=run, name=f"{rt.service}-route", daemon=True).start()


def off_worker(rt: ServiceRuntime, collect: Callable[[], T], deliver: Callable[[T], None], *, name: str,
               min_wait: float = 0.0) -> None:
    """Run `collect` on a thread of its own (it may block, e.g. on queries), then `deliver` its result on the
    worker, no sooner than `min_wait` [s] after the start (a window to watch the keys meanwhile)."""

    def run() -> None:
        t0 = time.monotonic()
        result = collect()
        time.sleep(max(0.0, min_wait - (time.monotonic() - t0)))
        rt.call_soon(lambda: deliver(result))

    threading.Thread(target=run, name=name, daemon=True).start()


def start_loop(loop: Callable[[threading.Event], None], name: str, then: Callable[[], None] | None = None,
               join: float = 2.0) -> Callable[[], None]:
    """Run `loop(stop)` on a thread of its own; the returned cleanup sets `stop`, joins the thread (up to
    `join` [s]), then runs `then`. For a node's own real-time loop, which must not wait behind the worker."""
    stop = threading.Event()
    thread = threading.Thread(target=loop, args=(stop,), name=name, daemon=True)
    thread.start()

    def cleanup() -> None:
        stop.set()
        thread.join(timeout=join)
        if then is not None:
            then()

    return cleanup


def write_json_atomic(path: Path, data: object) -> None:
    """Write `data` as indented JSON to `path` through a temporary file and a rename: a reader never sees
    half a file, so its existence can mean "done" (a run's report)."""
    strict_json.write(path, data)


def drain(rt: ServiceRuntime, timeout: float) -> bool:
    """Wait until no subscription of `rt` has samples parked, up to `timeout` [s]; False if some still are."""
    deadline = time.monotonic() + timeout
    while any(s.parked for s in rt.subscription_stats().values()):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def on_worker(rt: ServiceRuntime, fn: Callable[[], None], timeout: float) -> bool:
    """Run `fn` on the worker, after what is queued there, and wait for it up to `timeout` [s]; False if it
    has not run by then."""
    done = threading.Event()

    def run() -> None:
        fn()
        done.set()

    rt.call_soon(run)
    return done.wait(timeout)


def start_timer(rt: ServiceRuntime, period: float, tick: Callable[[], None], name: str) -> Callable[[], None]:
    """Run `tick` on the runtime's worker every `period` [s], from a timer thread that only schedules:
    one tick pending at most (none piled up behind a slow one), and after a stall (suspended,
    overloaded) the cadence restarts instead of bursting to catch up. Returns the cleanup."""
    stop, pending = threading.Event(), threading.Event()

    def run_tick() -> None:
        pending.clear()
        tick()

    def run() -> None:
        deadline = time.monotonic()
        while not stop.is_set():
            if not pending.is_set():
                pending.set()
                rt.call_soon(run_tick)
            deadline += period
            delay = deadline - time.monotonic()
            if delay < -period:
                deadline, delay = time.monotonic(), 0.0
            stop.wait(max(delay, 0.0))

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()

    def cleanup() -> None:
        stop.set()
        thread.join(timeout=1.0)

    return cleanup


def _cycle_of(msg: BaseModel) -> int:
    """`Answering`'s default key: the cycle id in the message's Header (every stage's output has one)."""
    return cast(Stamped, msg).header.cycle


class Answering(Generic[M]):
    """A publisher that remembers what it sent last: under the sim clock a step still waiting is sent again
    (services/vehicle_bridge/lockstep.py), and a node answers a repeat of the input it handled last with that
    same output (`again`) instead of handling it twice — no state of its core changes."""

    def __init__(self, pub: TypedPublisher[M], key: Callable[[M], object] = _cycle_of):
        self.pub, self.key = pub, key
        self.last: M | None = None

    def put(self, msg: M) -> M:
        self.last = self.pub.put(msg)
        return self.last

    def again(self, key: object) -> bool:
        """When `key` (a cycle, a step) is that of the last output: sent once more (True)."""
        if self.last is None or key is None or self.key(self.last) != key:
            return False
        self.pub.put(self.last)
        return True


class Waiting:
    """The inputs a node still lacks, kept in its Diagnostics notes and logged when they change."""

    def __init__(self, rt: ServiceRuntime):
        self.rt = rt
        self._missing: list[str] | None = None

    def check(self, **inputs: Any) -> list[str]:
        """Names (underscores as spaces) of the inputs that are None; [] when all are here."""
        missing = [name.replace("_", " ") for name, value in inputs.items() if value is None]
        if missing != self._missing:
            self._missing = missing
            self.rt.set_stats(notes=[f"waiting for {w}" for w in missing], ready=not missing)
            if missing:
                self.rt.log.info("waiting for %s", ", ".join(missing))
        return missing


#: Called after the runtime started with (runtime, node); may return a cleanup run at shutdown.
Starter = Callable[[ServiceRuntime, N], Callable[[], None] | None]


PARENT_ENV = "FCP_PARENT_PID"  # set by the supervisor for its children: they end when it dies
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(grace: float = 10.0) -> None:
    """End with the supervisor: SIGTERM when the process in $FCP_PARENT_PID dies, even by SIGKILL (Linux
    PR_SET_PDEATHSIG, so a killed `fcp run` leaves no service behind); exit at once if it is gone already.
    A watchdog thread backs the signal up (a shutdown that hangs on the dead router, a signal not seen):
    once the parent is gone it sends SIGTERM itself and, after `grace` [s], exits hard."""
    parent = os.environ.pop(PARENT_ENV, "")  # popped: not inherited by what this process starts
    if not parent.isdigit():
        return
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != int(parent):  # it died before prctl took effect
        sys.exit(0)

    def watch() -> None:
        while os.getppid() == int(parent):
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def serve(service: str, parser: argparse.ArgumentParser, args: argparse.Namespace,
          build: Callable[[ServiceRuntime, dict[str, object]], N],
          config_model: type[BaseModel] | None = None, on_start: Starter[N] | None = None,
          config: BaseModel | None = None) -> int:
    """Open the runtime, build the node, serve until SIGINT/SIGTERM.

    Bad flags or --config → parser.error (exit 2); a transport failure → one line, exit 1.
    Prints `ready <service> <instance>` once the node is live (the supervisor may read it).
    """
    die_with_parent()
    try:
        settings = ZenohSettings.from_args(args)
        if args.instance is not None:
            topics.chunk(args.instance, "instance")
        overrides = load_overrides(getattr(args, "config", None), config_model) if config_model else {}
    except (ValidationError, ValueError, OSError) as err:
        parser.error(str(err).splitlines()[0])
    try:
        with ServiceRuntime(service, settings, instance=args.instance, config=config) as rt:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, rt.stop_on_signal)
            node = build(rt, overrides)
            heap.settle()  # the node and its modules are built: no full collection rescans them in a cycle
            rt.start()
            cleanup = on_start(rt, node) if on_start else None
            print(f"ready {service} {rt.instance}", flush=True)
            try:
                rt.spin()
            finally:
                if cleanup:
                    cleanup()
    except TransportError as err:
        print(f"fcp service {service}: {err}", file=sys.stderr)
        return 1
    return 0
