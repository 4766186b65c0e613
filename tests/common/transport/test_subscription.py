"""Transport under bad input and load: stale headers are rejected and counted, and a 10× burst is
absorbed by bounded inputs (one parked sample per key for latest-value inputs, `maxlen` for queues),
every message not handed over counted in Diagnostics `dropped`."""

from __future__ import annotations

import threading
import time

import pytest

from common.messages import CommandMsg, Header
from common.transport import ServiceRuntime
from common.transport.subscription import Freshness


def _cmd(stamp_ns: int, seq: int, source: str = "tracker", cycle: int = 0) -> CommandMsg:
    return CommandMsg(header=Header(stamp_ns=stamp_ns, seq=seq, source=source, cycle=cycle), speed=1.0, accel=0.0,
                      steer=0.0, stop=False, reason="", path_cycle=cycle)


# -- freshness (pure) ---------------------------------------------------------------------
def test_repeats_far_stamps_and_out_of_order_are_stale():
    now = time.time_ns()
    f = Freshness(ordered=True)
    assert f.stale(_cmd(now, 5)) is None
    assert "repeat" in f.stale(_cmd(now, 5))
    assert "future" in f.stale(_cmd(now + 3600 * 10**9, 6))
    assert "before the newest" in f.stale(_cmd(now - 3600 * 10**9, 7))
    assert "out of order" in f.stale(_cmd(now - 10**6, 4))
    assert f.stale(_cmd(now + 10**6, 6)) is None


def test_a_restarted_publisher_counting_from_zero_is_fresh():
    now = time.time_ns()
    f = Freshness(ordered=True)
    assert f.stale(_cmd(now, 900)) is None
    assert f.stale(_cmd(now + 10**6, 0)) is None  # seq from 0 again, newer stamp


def test_a_queue_accepts_interleaved_publishers_of_one_source_but_not_repeats():
    """Two governors publish partitions as `decision`, stamps interleaved by a few ms."""
    now = time.time_ns()
    f = Freshness(ordered=False)
    assert f.stale(_cmd(now + 2_000_000, 10)) is None
    assert f.stale(_cmd(now + 1_000_000, 3)) is None  # the other instance, slightly older
    assert f.stale(_cmd(now + 1_000_000, 3)) is not None


def test_a_replayed_log_is_consistently_old_and_accepted():
    old = time.time_ns() - 24 * 3600 * 10**9
    f = Freshness(ordered=True)
    for i in range(5):
        assert f.stale(_cmd(old + i * 10**8, i)) is None


def test_messages_without_a_header_are_not_judged():
    assert Freshness(ordered=True).stale(object()) is None


# -- a 10× burst over real Zenoh -------------------------------------------------------------
@pytest.mark.integration
def test_a_burst_is_absorbed_by_bounded_inputs_and_counted(zenoh_settings, wait_for):
    burst, maxlen = 500, 16  # 10× the 50 Hz command rate for a second, sent as fast as possible
    handled_latest: list[int] = []
    handled_queue: list[int] = []
    peak = {"latest": 0, "queue": 0}
    key_l, key_q = f"fcp/{zenoh_settings.namespace}/control/command", f"fcp/{zenoh_settings.namespace}/path/local"

    with ServiceRuntime("sink", zenoh_settings) as sink, ServiceRuntime("tracker", zenoh_settings) as src:
        def slow_latest(m: CommandMsg) -> None:
            handled_latest.append(m.header.seq)
            time.sleep(0.002)

        def slow_queue(m: CommandMsg) -> None:
            handled_queue.append(m.header.seq)
            time.sleep(0.002)

        sink.subscribe_latest(key_l, CommandMsg, slow_latest)
        sink.subscribe_queue(key_q, CommandMsg, slow_queue, maxlen=maxlen)
        sink.start()
        pub_l, pub_q = src.publisher(key_l, CommandMsg), src.publisher(key_q, CommandMsg)
        wait_for(lambda: pub_l.matched and pub_q.matched, what="the sink's subscriptions")
        stop = threading.Event()

        def watch() -> None:
            while not stop.is_set():
                st = sink.subscription_stats()
                peak["latest"] = max(peak["latest"], st[key_l].parked)
                peak["queue"] = max(peak["queue"], st[key_q].parked)
                time.sleep(0.0005)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        for i in range(burst):
            pub_l.put(_cmd(0, 0, cycle=i))
            pub_q.put(_cmd(0, 0, cycle=i))
        wait_for(lambda: sink.subscription_stats()[key_l].arrived == burst
                 and sink.subscription_stats()[key_q].arrived == burst, timeout=10.0, what="the burst")
        wait_for(lambda: all(s.parked == 0 for s in sink.subscription_stats().values()), timeout=10.0,
                 what="the worker to drain")
        stop.set()
        watcher.join()
        d = sink.diagnostics()

    assert peak["latest"] <= 1 and peak["queue"] <= maxlen  # bounded, whatever the burst
    assert handled_latest[-1] == burst - 1  # the newest always gets through
    assert handled_queue[-1] == burst - 1
    assert handled_latest == sorted(handled_latest) and handled_queue == sorted(handled_queue)
    assert d.dropped_by_key[key_l] == burst - len(handled_latest)
    assert d.dropped_by_key[key_q] == burst - len(handled_queue)
    assert d.dropped == d.dropped_by_key[key_l] + d.dropped_by_key[key_q] > 0
    assert d.rejected == 0 and d.errors == 0
