"""nodekit/: the threads a node gets from the runtime, over a real Zenoh session."""

from __future__ import annotations

import threading

import pytest

from common.transport import ServiceRuntime
from nodekit.threads import drain, off_worker, on_worker, start_loop, start_timer

pytestmark = pytest.mark.integration


def test_off_worker_collects_on_its_own_thread_and_delivers_on_the_worker(zenoh_settings, wait_for):
    seen: list[tuple[str, object]] = []
    with ServiceRuntime("svc", zenoh_settings) as rt:
        off_worker(rt, lambda: seen.append(("collect", threading.current_thread().name)) or 42,
                   lambda value: seen.append((threading.current_thread().name, value)), name="svc-join", min_wait=0.05)
        wait_for(lambda: len(seen) == 2, what="delivery")
    assert seen == [("collect", "svc-join"), ("svc-worker", 42)]


def test_on_worker_runs_after_the_queue_and_says_whether_it_ran(zenoh_settings):
    order: list[str] = []
    release = threading.Event()
    with ServiceRuntime("svc", zenoh_settings) as rt:
        rt.call_soon(lambda: order.append("queued"))
        assert on_worker(rt, lambda: order.append("fn"), timeout=10.0)
        assert order == ["queued", "fn"]
        rt.call_soon(lambda: release.wait(10.0))  # a busy worker
        assert not on_worker(rt, lambda: order.append("late"), timeout=0.05)
        release.set()
        assert drain(rt, timeout=1.0)  # no subscriptions: nothing parked


def test_start_loop_runs_until_the_cleanup_and_timers_tick_on_the_worker(zenoh_settings, wait_for):
    ticks, loops = [], []
    with ServiceRuntime("svc", zenoh_settings) as rt:
        stop_timer = start_timer(rt, 0.01, lambda: ticks.append(threading.current_thread().name), "svc-timer")

        def loop(stop: threading.Event) -> None:
            while not stop.wait(0.01):
                loops.append(threading.current_thread().name)

        after: list[int] = []
        stop_loop = start_loop(loop, "svc-loop", then=lambda: after.append(len(loops)))
        wait_for(lambda: len(ticks) >= 3 and len(loops) >= 3, what="ticks and loops")
        stop_loop()
        stop_timer()
        n = len(loops)
        assert after == [n]  # `then` ran once, after the loop ended
        assert not any(t.name == "svc-loop" for t in threading.enumerate())
        assert len(loops) == n and set(loops) == {"svc-loop"} and set(ticks) == {"svc-worker"}

