"""A service's counters and the Diagnostics they make: counts per key, latency windows, rates, throttled logs."""

from __future__ import annotations

import logging

import pytest

from common.codec import DecodeError
from common.transport.counters import Counters, Identity, Throttle

LOG = logging.getLogger("fcp.test-counters")


def counters() -> Counters:
    return Counters(Identity(service="svc", instance="i1", pid=42, run_id="run-a"), LOG)


def test_the_diagnostics_carry_every_count_by_key_and_who_counted():
    c = counters()
    c.watch("k1")
    c.watch("k2")
    for _ in range(3):
        c.received("k1")
    c.received("k2")
    c.reject("k1", "fcp/x/k1", DecodeError("bad"))
    c.reject("k2", "fcp/x/k2", "foreign run b (this run run-a)")
    c.reject("k2", "fcp/x/k2", "stale")
    c.sent("out.send", 0.5)
    c.sent("out.send", 1.5)
    try:
        raise RuntimeError("handler")
    except RuntimeError:
        c.failed("k1")
    c.set_stats(state="running", notes=["waiting for the road"], ready=True, latency_ms={"po": 3})
    d = c.diagnostics({"k1": 2, "k2": 0})
    assert (d.service, d.instance, d.pid, d.header.run, d.header.source) == ("svc", "i1", 42, "run-a", "svc")
    assert (d.state, d.notes, d.ready) == ("running", ["waiting for the road"], True)
    assert (d.published, d.received, d.rejected, d.dropped, d.errors) == (2, 4, 3, 2, 1)
    assert d.rejected_by_key == {"k1": 1, "k2": 2} and d.dropped_by_key == {"k1": 2, "k2": 0}
    assert d.latency_ms["po"] == 3.0
    assert d.latency_ms["out.send.p50"] == 1.0 and d.latency_ms["out.send.max"] == 1.5
    assert d.latency_ms["out.send.last"] == 1.5


def test_a_latency_window_keeps_its_last_samples():
    c = counters()
    c.observe({"a": 100.0})
    for ms in range(1, 11):
        c.observe({"a": float(ms), "b": 2.0 * ms}, window=10)  # "a" was made with the default window
    c.observe({"w": 1000.0}, window=3)
    for ms in (1.0, 2.0, 3.0):
        c.observe({"w": ms}, window=3)
    lat = c.diagnostics({}).latency_ms
    assert lat["a.max"] == 100.0 and lat["a.last"] == 10.0
    assert lat["b.p50"] == pytest.approx(11.0) and lat["b.max"] == 20.0
    assert lat["w.max"] == 3.0 and lat["w.p50"] == 2.0  # the 1000 ms fell out of its window of 3
    assert lat["w.p99"] == pytest.approx(2.98)


def test_rates_are_the_arrivals_since_the_last_update():
    c = counters()
    c.watch("k")
    c.update_rates({"k": 0})
    assert c.diagnostics({}).rates_hz["k"] == 0.0
    c.update_rates({"k": 50})
    assert c.diagnostics({}).rates_hz["k"] > 0


def test_rejections_are_logged_at_most_once_a_second_per_key_with_the_count_held_back(caplog):
    c = counters()
    c.watch("k")
    with caplog.at_level(logging.WARNING, logger=LOG.name):
        for _ in range(5):
            c.reject("k", "fcp/x/k", "bad")
        c.reject("other", "fcp/x/other", "bad")
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["rejected payload on fcp/x/k: bad", "rejected payload on fcp/x/other: bad"]
    assert c.diagnostics({}).rejected_by_key == {"k": 5, "other": 1}


def test_a_throttle_counts_what_it_held_back(monkeypatch):
    now = [100.0]
    monkeypatch.setattr("common.transport.counters.time.monotonic", lambda: now[0])
    t = Throttle(period=1.0)
    assert t.admit() == 0
    assert t.admit() is None and t.admit() is None
    now[0] += 1.0
    assert t.admit() == 2
