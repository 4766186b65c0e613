"""A stop request that a signal handler can make without taking a lock.

`threading.Event.set` takes the event's lock. A signal handler runs on the main thread between two
bytecodes, possibly inside `Event.wait` or inside an earlier handler's `set`, which hold that lock: a
second signal then blocks the main thread on a lock it holds itself, for ever. Seen when a supervisor
was killed: each of its services got SIGTERM twice (PR_SET_PDEATHSIG and the parent watchdog) and hung
until the watchdog's hard exit 10 s later.
"""

from __future__ import annotations

import threading
import time

POLL_S = 0.05
"""[s] how soon a waiter sees a stop requested from a signal handler."""


class StopRequest:
    """Event-like (`set`, `is_set`, `wait`); `on_signal` is the lock-free setter for signal handlers."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._signalled = False  # a plain attribute store: what a handler may do safely

    def set(self) -> None:
        """Request the stop (from any thread; not from a signal handler)."""
        self._event.set()

    def on_signal(self, *_: object) -> None:
        """Request the stop from a signal handler: `signal.signal(SIGTERM, stop.on_signal)`."""
        self._signalled = True

    def is_set(self) -> bool:
        return self._signalled or self._event.is_set()

    def wait_set(self, timeout: float | None = None) -> bool:
        """Block until `set` or `timeout` [s], without polling: for a thread that ends on the `set` a signal leads
        to (the main thread's `wait` sees the signal, and the shutdown it starts calls `set`)."""
        return self._event.wait(timeout)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the stop is requested or `timeout` [s] passed (None: no limit); True once requested."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0:
                return False
            self._event.wait(left)
        return True
