"""The worker of a service: one thread that runs every handler in turn, so a node needs no locks of its own.

What wakes it is a `Task` in its ready queue: a subscription with samples parked, or a `Job` (an admin request,
`call_soon`). A task is taken under the worker's lock (`take`: what to work on, the parked sample and its arrival
time bound into it) and run outside it, so a Zenoh callback parking the next sample never waits on a handler.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Protocol

JOIN_TIMEOUT = 5.0
"""[s] how long `close` waits for a handler still running."""


class Task(Protocol):
    def take(self) -> Callable[[], None]:
        """Under the worker's lock: the work to do now (run outside the lock); a task with more to do queues
        itself again (`Worker.push`)."""
        ...


class Job:
    """A one-off piece of work (an admin request, `call_soon`); `cancel` runs instead when the worker closes
    before it got to it (an admin query is dropped, so its caller stops waiting)."""

    def __init__(self, fn: Callable[[], None], cancel: Callable[[], None] | None = None):
        self.fn = fn
        self._cancel = cancel

    def cancel(self) -> None:
        if self._cancel is not None:
            self._cancel()

    def take(self) -> Callable[[], None]:
        return self.fn


class Worker:
    """One thread draining a ready queue of tasks, in order; `lock` guards the queue and whatever the tasks
    park for it (the subscriptions' samples and counters)."""

    def __init__(self, name: str):
        self.lock = threading.Condition(threading.Lock())
        self._ready: deque[Task] = deque()
        self._closing = False
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def closing(self) -> bool:
        return self._closing

    def push(self, task: Task) -> None:
        """Queue `task` and wake the thread. Call it holding `lock`."""
        self._ready.append(task)
        self.lock.notify()

    def submit(self, job: Job) -> bool:
        """Queue `job`; False (not queued) once the worker is closing."""
        with self.lock:
            if self._closing:
                return False
            self.push(job)
            return True

    def pending(self) -> int:
        """Tasks in the ready queue now."""
        with self.lock:
            return len(self._ready)

    def _work(self) -> None:
        while True:
            with self.lock:
                while not self._ready and not self._closing:
                    self.lock.wait()
                if self._closing:
                    return
                work = self._ready.popleft().take()
            work()

    def close(self) -> None:
        """Stop taking tasks: the jobs still queued are cancelled, a handler running is waited for (up to
        JOIN_TIMEOUT), unless `close` is called from it. Idempotent."""
        with self.lock:
            self._closing = True
            dropped = [t for t in self._ready if isinstance(t, Job)]
            self._ready.clear()
            self.lock.notify_all()
        for job in dropped:  # an admin query left unanswered is dropped: final for its caller at once
            job.cancel()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=JOIN_TIMEOUT)
