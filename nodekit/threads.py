"""A node's threads beside the runtime's worker: timers and loops of its own, work off the worker and
calls onto it, and the wait until no input is parked."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TypeVar

from common.transport import ServiceRuntime

T = TypeVar("T")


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
