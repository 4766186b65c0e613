"""The worker: one thread running its tasks in order; a task with more to do queues itself again; closing
cancels the jobs it will not run and waits for the one running."""

from __future__ import annotations

import threading
from collections.abc import Callable

from common.transport.worker import Job, Worker


class Countdown:
    """A task with `n` pieces of work: queues itself again until done (as a subscription with samples parked)."""

    def __init__(self, worker: Worker, n: int, done: list[tuple[str, int]], name: str):
        self.worker, self.n, self.done, self.name = worker, n, done, name

    def take(self) -> Callable[[], None]:
        self.n -= 1
        if self.n > 0:
            self.worker.push(self)
        piece = self.n
        return lambda: self.done.append((self.name, piece))


def test_tasks_run_in_turn_on_the_worker_thread_and_a_task_with_more_queues_itself_again(wait_for):
    worker = Worker("w-test")
    done: list[tuple[str, int]] = []
    threads: set[str] = set()
    worker.start()
    try:
        with worker.lock:  # queued together: a and b take turns, a piece each
            worker.push(Countdown(worker, 3, done, "a"))
            worker.push(Countdown(worker, 2, done, "b"))
        assert worker.submit(Job(lambda: threads.add(threading.current_thread().name)))
        wait_for(lambda: len(done) == 5 and threads, what="every piece run")
        assert done == [("a", 2), ("b", 1), ("a", 1), ("b", 0), ("a", 0)]
        assert threads == {"w-test"} and worker.pending() == 0
    finally:
        worker.close()


def test_closing_cancels_the_queued_jobs_waits_for_the_running_one_and_refuses_new_ones(wait_for):
    worker = Worker("w-close")
    entered, release = threading.Event(), threading.Event()
    ran, cancelled = [], []
    worker.start()
    assert worker.submit(Job(lambda: (entered.set(), release.wait(10.0), ran.append("busy"))))
    assert entered.wait(5.0)
    assert worker.submit(Job(lambda: ran.append("queued"), cancel=lambda: cancelled.append("queued")))
    assert worker.pending() == 1
    closing = threading.Thread(target=worker.close)
    closing.start()
    wait_for(lambda: cancelled, what="the queued job cancelled")
    assert closing.is_alive() and worker.closing  # still waiting for the running job
    assert not worker.submit(Job(lambda: ran.append("late")))
    release.set()
    closing.join(timeout=10.0)
    assert not closing.is_alive()
    assert ran == ["busy"] and cancelled == ["queued"] and worker.pending() == 0
    worker.close()  # idempotent


def test_a_job_may_close_its_own_worker():
    worker = Worker("w-self")
    worker.start()
    closed = threading.Event()
    assert worker.submit(Job(lambda: (worker.close(), closed.set())))  # no join of itself
    assert closed.wait(10.0)
