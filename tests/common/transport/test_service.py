"""ServiceRuntime over real Zenoh sessions on loopback (router fixture, multicast scouting off): typed pub/sub
on the worker, the counters in its Diagnostics, runs told apart, admin queryables, liveliness, lifecycle."""

from __future__ import annotations

import json
import logging
import os
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from common import topics
from common.codec import decode, encode
from common.messages import AdminEventMsg, CommandMsg, CorridorMsg, DiagnosticsMsg, Header
from common.transport import (
    ServiceRuntime,
    list_alive,
    open_session,
    query_admin,
    query_status,
)

pytestmark = pytest.mark.integration


def cmd(cycle: int = 0, reason: str = "") -> CommandMsg:
    return CommandMsg(header=Header.for_cycle(cycle), speed=1.0, accel=0.0, steer=0.0, stop=False, reason=reason,
                      path_cycle=None)


class DemoConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    horizon: int = Field(100, description="knots")
    ds: float = Field(1.0, description="[m]")


def get_replies(session: zenoh.Session, key: str, **parameters: str) -> list[zenoh.Reply]:
    return query_admin(session, key, parameters=parameters)


# -- pub/sub ---------------------------------------------------------------------------
def test_typed_pub_sub_delivers_stamped_messages_on_the_worker(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    got, threads = [], []
    with ServiceRuntime("tx", zenoh_settings) as tx, ServiceRuntime("rx", zenoh_settings) as rx:
        rx.subscribe_queue(key, CommandMsg, lambda msg: (got.append(msg), threads.append(threading.current_thread().name)))
        pub = tx.publisher(key, CommandMsg)
        assert tx.publisher(key, CommandMsg) is pub
        wait_for(lambda: pub.matched, what="subscriber match")
        sent = [pub.put(cmd(cycle=10 + i)) for i in range(5)]
        wait_for(lambda: len(got) == 5, what="5 messages")
        assert got == sent
        assert [m.header.seq for m in got] == [0, 1, 2, 3, 4]
        assert [m.header.cycle for m in got] == [10, 11, 12, 13, 14]  # copied forward, not restamped
        assert {m.header.source for m in got} == {"tx"}
        stamps = [m.header.stamp_ns for m in got]
        assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 10e9
        assert set(threads) == {"rx-worker"}  # never the Zenoh callback thread
        assert tx.diagnostics().published == 5
        assert rx.diagnostics().received == 5
        with pytest.raises(TypeError):
            pub.put(CorridorMsg(header=Header.for_cycle(0), s=np.zeros(1), d_lb=np.zeros(1), d_ub=np.zeros(1),
                                blocked=[False], governor="", epoch=0))
        with pytest.raises(ValueError, match="already publishes"):
            tx.publisher(key, CorridorMsg)


def test_each_message_received_and_sent_is_timed_in_the_diagnostics(zenoh_settings, wait_for):
    """The runtime's own windows: per input key its hop, wait, decode and handler times; per output its send."""
    v = zenoh_settings.namespace
    got = []

    def slow(msg: CommandMsg) -> None:
        time.sleep(0.05)  # a handler taking 50 ms
        got.append(msg)

    with ServiceRuntime("tx", zenoh_settings) as tx, ServiceRuntime("rx", zenoh_settings) as rx:
        rx.subscribe_queue(topics.command(v), CommandMsg, slow)
        pub = tx.publisher(topics.command(v), CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        for i in range(3):
            pub.put(cmd(cycle=i))
        wait_for(lambda: len(got) == 3, what="3 messages")
        received = rx.diagnostics().latency_ms
        sent = tx.diagnostics().latency_ms
    leaf = rx.leaf(topics.command(v))
    assert leaf == "control/command" and rx.leaf("elsewhere/key") == "elsewhere/key"
    for what in ("hop", "wait", "decode", "handle"):
        assert 0 <= received[f"{leaf}.{what}.p50"] <= received[f"{leaf}.{what}.max"], what
    assert received[f"{leaf}.handle.p50"] >= 50.0  # the handler's sleep [ms]
    # the second and third, put right after the first, waited for its handler on the worker
    assert received[f"{leaf}.wait.max"] >= 20.0
    assert received[f"{leaf}.decode.p50"] < received[f"{leaf}.handle.p50"]
    assert sent[f"{leaf}.send.p50"] > 0 and f"{leaf}.hop.p50" not in sent


def test_malformed_payloads_are_counted_reported_and_survived(zenoh_settings, wait_for, caplog):
    v = zenoh_settings.namespace
    key = topics.command(v)
    got, diags = [], []
    probe = open_session(zenoh_settings)
    try:
        probe.declare_subscriber(topics.diag(v, "rx"), lambda s: diags.append(decode(s.payload.to_bytes(), DiagnosticsMsg)))
        with ServiceRuntime("rx", zenoh_settings, diag_period=0.1) as rx, ServiceRuntime("tx", zenoh_settings) as tx:
            rx.subscribe_latest(key, CommandMsg, got.append)
            rx.start()
            pub = tx.publisher(key, CommandMsg)
            raw = probe.declare_publisher(key)  # the probe's session learns of the subscriber on its own
            wait_for(lambda: pub.matched and raw.matching_status.matching, what="subscriber match")
            nan = msgpack.unpackb(encode(cmd()))
            nan["speed"] = float("nan")
            bad = [
                os.urandom(64),
                encode(AdminEventMsg(header=Header.for_cycle(0), service="x", instance="y", event="z", detail={})),
                msgpack.packb(nan),
            ]
            with caplog.at_level(logging.WARNING, logger="fcp.rx"):
                t0 = time.monotonic()
                for i, payload in enumerate(bad, start=1):
                    raw.put(payload)
                    wait_for(lambda i=i: rx.diagnostics().rejected == i, what=f"rejection {i}")
                elapsed = time.monotonic() - t0
            pub.put(cmd(cycle=7))
            wait_for(lambda: got, what="the good message after the bad ones")
            assert got[-1].header.cycle == 7
            d = rx.diagnostics()
            assert (d.rejected, d.received, d.rejected_by_key) == (3, 1, {key: 3})
            warnings = [r for r in caplog.records if "rejected payload" in r.getMessage()]
            assert 1 <= len(warnings) <= 1 + int(elapsed)  # rate-limited: at most once a second per key
            diag = wait_for(lambda: next((x for x in reversed(diags) if x.received == 1), None), what="diagnostics")
            assert diag.rejected == 3 and diag.rejected_by_key == {key: 3}
            assert diag.service == "rx" and diag.pid == os.getpid() and diag.state == "running"
            assert key in diag.rates_hz
    finally:
        probe.close()


def test_rejection_log_is_rate_limited_per_key(zenoh_settings, wait_for, caplog):
    v = zenoh_settings.namespace
    key = topics.corridor(v)
    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("rx", zenoh_settings) as rx, caplog.at_level(logging.WARNING, logger="fcp.rx"):
            rx.subscribe_queue(key, CorridorMsg, lambda m: None, maxlen=1000)
            pub = probe.declare_publisher(key)
            wait_for(lambda: pub.matching_status.matching, what="subscriber match")
            t0 = time.monotonic()
            for _ in range(50):
                pub.put(b"\xc1")  # msgpack's one never-used byte
            wait_for(lambda: rx.diagnostics().rejected == 50, what="50 rejections")
            elapsed = time.monotonic() - t0
        warnings = [r for r in caplog.records if "rejected payload" in r.getMessage()]
        assert 1 <= len(warnings) <= 1 + int(elapsed)
    finally:
        probe.close()


def _send_until_handled(pub, handled, reason: str, timeout: float = 5.0) -> None:
    """Publish a sentinel every 20 ms until the handler has seen it (it may be superseded)."""
    deadline = time.monotonic() + timeout
    while not any(m.reason == reason for m in list(handled)):
        assert time.monotonic() < deadline, "sentinel never handled"
        pub.put(cmd(reason=reason))
        time.sleep(0.02)  # pacing the re-sends, not synchronisation: the loop waits on delivery


def test_burst_to_a_slow_latest_subscriber_keeps_one_sample(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    handled, parked = [], []
    burst_in = threading.Event()  # the first message's handling lasts until the burst has arrived, however slow
    with ServiceRuntime("rx", zenoh_settings) as rx, ServiceRuntime("tx", zenoh_settings) as tx:

        def slow(msg: CommandMsg) -> None:
            parked.append(rx.subscription_stats()[key].parked)
            handled.append(msg)
            burst_in.wait(30.0)
            time.sleep(0.005)  # a 5 ms stage

        rx.subscribe_latest(key, CommandMsg, slow)
        pub = tx.publisher(key, CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        for i in range(1000):
            pub.put(cmd(cycle=i, reason="burst"))
        # The callback keeps up while the handler can't: arrivals run far ahead of handling.
        wait_for(lambda: rx.subscription_stats()[key].arrived >= 900, what="burst arrival")
        assert len(handled) <= 1  # the handler, still on the first, let every later one replace the parked one
        burst_in.set()
        _send_until_handled(pub, handled, "end")
        stats = rx.subscription_stats()[key]
        d = rx.diagnostics()
        assert max(parked) <= 1 and stats.parked <= 1
        assert d.received == len(handled) < 300
        assert stats.dropped == d.dropped_by_key[key] >= 900 - len(handled)
        assert stats.arrived == len(handled) + stats.dropped + stats.parked
        cycles = [m.header.cycle for m in handled if m.reason == "burst"]
        assert cycles == sorted(cycles)  # the newest each time, never an older one


def test_burst_to_a_slow_queue_subscriber_is_bounded_and_in_order(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    handled, parked = [], []
    with ServiceRuntime("rx", zenoh_settings) as rx, ServiceRuntime("tx", zenoh_settings) as tx:

        def slow(msg: CommandMsg) -> None:
            parked.append(rx.subscription_stats()[key].parked)
            handled.append(msg)
            time.sleep(0.002)

        rx.subscribe_queue(key, CommandMsg, slow, maxlen=10)
        pub = tx.publisher(key, CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        for i in range(300):
            pub.put(cmd(cycle=i, reason="burst"))
        _send_until_handled(pub, handled, "end")
        stats = rx.subscription_stats()[key]
        assert max(parked) <= 10
        assert stats.dropped > 0 and rx.diagnostics().dropped == stats.dropped
        cycles = [m.header.cycle for m in handled if m.reason == "burst"]
        assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
        assert cycles[-1] == 299  # overflow evicts the oldest, the newest survive


def test_a_handler_sees_how_many_wait_behind_and_a_skip_counts_as_dropped(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    release, behind, handled = threading.Event(), [], []
    with ServiceRuntime("rx", zenoh_settings) as rx, ServiceRuntime("tx", zenoh_settings) as tx:

        def handle(msg: CommandMsg) -> None:
            if msg.reason == "first":
                release.wait(5.0)  # the others arrive meanwhile
            behind.append(rx.subscription_stats()[key].parked)
            if msg.reason == "skip":
                rx.skip(key)
            handled.append(msg)

        rx.subscribe_queue(key, CommandMsg, handle, maxlen=10)
        pub = tx.publisher(key, CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        pub.put(cmd(cycle=0, reason="first"))
        wait_for(lambda: rx.subscription_stats()[key].arrived == 1, what="the first one taken")
        for i, reason in enumerate(("skip", "skip", "last"), start=1):
            pub.put(cmd(cycle=i, reason=reason))
        wait_for(lambda: rx.subscription_stats()[key].parked == 3, what="three waiting")
        release.set()
        wait_for(lambda: len(handled) == 4, what="all four handled")
        assert behind == [3, 2, 1, 0]
        assert rx.subscription_stats()[key].dropped == 2 and rx.diagnostics().dropped_by_key[key] == 2


def test_handler_exceptions_are_counted_and_delivery_continues(zenoh_settings, wait_for, caplog):
    v = zenoh_settings.namespace
    key = topics.command(v)
    got = []

    def picky(msg: CommandMsg) -> None:
        if msg.reason == "boom":
            raise RuntimeError("boom")
        got.append(msg)

    with ServiceRuntime("rx", zenoh_settings) as rx, ServiceRuntime("tx", zenoh_settings) as tx:
        rx.subscribe_queue(key, CommandMsg, picky)
        pub = tx.publisher(key, CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        with caplog.at_level(logging.ERROR, logger="fcp.rx"):
            pub.put(cmd(reason="boom"))
            pub.put(cmd(reason="ok"))
            wait_for(lambda: got, what="the message after the failing one")
        assert rx.diagnostics().errors == 1
        assert any("handler for" in r.getMessage() for r in caplog.records)


def test_raw_subscription_and_call_soon(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    raws, ran = [], []
    with ServiceRuntime("rec", zenoh_settings) as rec, ServiceRuntime("tx", zenoh_settings) as tx:
        rec.subscribe_raw(f"fcp/{v}/**", raws.append)
        pub = tx.publisher(topics.command(v), CommandMsg)
        wait_for(lambda: pub.matched, what="subscriber match")
        sent = pub.put(cmd(cycle=3))
        wait_for(lambda: raws, what="raw sample")
        assert raws[0].key == topics.command(v)
        assert decode(raws[0].payload, CommandMsg) == sent
        rec.call_soon(lambda: ran.append(threading.current_thread().name))
        wait_for(lambda: ran, what="call_soon")
        assert ran == ["rec-worker"]


def test_messages_of_another_run_are_rejected_counted_and_never_delivered(zenoh_settings, wait_for):
    """A runtime of run A stamps A on what it publishes and takes only run A's messages: another run's, or a
    process outside any run, is rejected per key (queue, latest and raw subscriptions alike); a runtime
    outside any run takes every run's."""
    v = zenoh_settings.namespace
    key, raw_key = topics.command(v), topics.corridor(v)
    run = {r: zenoh_settings.model_copy(update={"run_id": r}) for r in ("run-a", "run-b", "")}
    got, latest, raws, anyone = [], [], [], []
    with ServiceRuntime("rx", run["run-a"]) as rx, ServiceRuntime("obs", run[""]) as obs, \
            ServiceRuntime("tx", run["run-a"]) as tx_a, ServiceRuntime("tx", run["run-b"]) as tx_b, \
            ServiceRuntime("tx", run[""]) as tx_none:
        rx.subscribe_queue(key, CommandMsg, got.append)
        rx.subscribe_latest(topics.diag(v, "x"), CommandMsg, latest.append)
        rx.subscribe_raw(raw_key, raws.append)
        obs.subscribe_queue(key, CommandMsg, anyone.append)
        pubs = {r: t.publisher(key, CommandMsg) for r, t in (("run-a", tx_a), ("run-b", tx_b), ("", tx_none))}
        wait_for(lambda: all(p.matched for p in pubs.values()), what="subscriber match")
        assert pubs["run-b"].put(cmd(cycle=1)).header.run == "run-b"
        pubs[""].put(cmd(cycle=2))
        wait_for(lambda: rx.diagnostics().rejected_by_key.get(key) == 2, what="two foreign messages rejected")
        sent = pubs["run-a"].put(cmd(cycle=3))
        wait_for(lambda: got, what="the message of its own run")
        assert [m.header.cycle for m in got] == [3] and got[0] == sent and sent.header.run == "run-a"
        wait_for(lambda: len(anyone) == 3, what="the observer outside any run takes all three")
        assert sorted(m.header.run for m in anyone) == ["", "run-a", "run-b"]
        # latest-value and raw subscriptions reject the same way
        for t, rejected in ((tx_b, 1), (tx_a, 1)):  # one at a time: a latest-value key keeps only the newest
            p = t.publisher(topics.diag(v, "x"), CommandMsg)
            wait_for(lambda p=p: p.matched, what="latest subscriber match")
            p.put(cmd(cycle=4))
            wait_for(lambda r=rejected: rx.diagnostics().rejected_by_key.get(topics.diag(v, "x")) == r,
                     what="the foreign latest message rejected")
        wait_for(lambda: latest, what="the latest message of its own run")
        assert [m.header.run for m in latest] == ["run-a"]
        corridor = CorridorMsg(header=Header.for_cycle(5), s=np.zeros(1), d_lb=np.zeros(1), d_ub=np.ones(1),
                               blocked=[False], governor="g", epoch=1)
        for t in (tx_b, tx_a):
            p = t.publisher(raw_key, CorridorMsg)
            wait_for(lambda p=p: p.matched, what="raw subscriber match")
            p.put(corridor)
        wait_for(lambda: raws, what="the raw payload of its own run")
        wait_for(lambda: rx.diagnostics().rejected_by_key.get(raw_key) == 1, what="the raw foreign payload")
        assert [decode(r.payload, CorridorMsg).header.run for r in raws] == ["run-a"]
        d = rx.diagnostics()
        assert d.rejected_by_key == {key: 2, topics.diag(v, "x"): 1, raw_key: 1}
        assert d.received == 3 and d.header.run == "run-a"
        assert obs.diagnostics().rejected == 0


def test_another_runs_message_never_supersedes_a_parked_one_of_this_run(zenoh_settings, wait_for):
    """A latest-value subscription keeps the newest message of its own run: a foreign one arriving while the
    worker is busy is rejected at once, not parked over it (a lockstep step's state would be lost)."""
    v = zenoh_settings.namespace
    key = topics.command(v)
    run = {r: zenoh_settings.model_copy(update={"run_id": r}) for r in ("run-a", "run-b")}
    got: list[CommandMsg] = []
    busy, entered = threading.Event(), threading.Event()
    with ServiceRuntime("rx", run["run-a"]) as rx, ServiceRuntime("tx", run["run-a"]) as tx_a, \
            ServiceRuntime("tx", run["run-b"]) as tx_b:
        rx.subscribe_latest(key, CommandMsg, got.append)
        ours, theirs = tx_a.publisher(key, CommandMsg), tx_b.publisher(key, CommandMsg)
        wait_for(lambda: ours.matched and theirs.matched, what="subscriber match")
        rx.call_soon(lambda: (entered.set(), busy.wait(10.0)))  # the worker busy: what comes is parked
        assert entered.wait(5.0)
        ours.put(cmd(cycle=1))
        wait_for(lambda: rx.subscription_stats()[key].parked == 1, what="ours parked")
        theirs.put(cmd(cycle=2))
        wait_for(lambda: rx.diagnostics().rejected_by_key.get(key) == 1, what="theirs rejected on arrival")
        assert rx.subscription_stats()[key].dropped == 0
        busy.set()
        wait_for(lambda: got, what="ours delivered")
        assert [m.header.cycle for m in got] == [1] and got[0].header.run == "run-a"


# -- liveliness and admin --------------------------------------------------------------
def test_liveliness_token_appears_on_start_and_disappears_on_close(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    me = topics.AliveKey(namespace=v, service="svc", instance="i1")
    probe = open_session(zenoh_settings)
    try:
        rt = ServiceRuntime("svc", zenoh_settings, instance="i1")
        try:
            assert me not in list_alive(probe, v)  # not before start(): subscriptions come first
            rt.start()
            wait_for(lambda: me in list_alive(probe, v), what="token")
        finally:
            rt.close()
        assert rt.session.is_closed()
        wait_for(lambda: me not in list_alive(probe, v), what="token gone")
        rt.close()  # idempotent
    finally:
        probe.close()


def test_a_closing_runtime_drops_the_admin_queries_it_will_not_answer(zenoh_settings, wait_for):
    """A query parked behind a busy worker when the runtime closes gets no answer, but its caller is not left
    waiting out its timeout (a `fcp swap` right after a governor stood down would wait 5 s for it)."""
    v = zenoh_settings.namespace
    entered, release = threading.Event(), threading.Event()
    replies: dict[str, list] = {}
    probe = open_session(zenoh_settings)
    rt = ServiceRuntime("svc", zenoh_settings, instance="c")
    try:
        rt.add_admin("slow", lambda req: (entered.set(), release.wait(30.0), {"ok": True})[-1])
        rt.start()
        # the token is declared after the queryable, on the same link: once the router has it, it routes there
        wait_for(lambda: ("svc", "c") in {(a.service, a.instance) for a in list_alive(probe, v, timeout=0.5)},
                 what="the runtime's liveliness token")

        def ask(name: str) -> None:
            replies[name] = query_admin(probe, topics.admin(v, "svc", "slow"), timeout=60.0)

        first = threading.Thread(target=ask, args=("first",), daemon=True)
        first.start()
        wait_for(entered.is_set, what="the worker busy with the first query")
        parked = threading.Thread(target=ask, args=("parked",), daemon=True)
        parked.start()
        wait_for(rt._worker.pending, what="the second query parked")
        closing = threading.Thread(target=rt.close, daemon=True)
        closing.start()
        wait_for(lambda: not parked.is_alive(), timeout=20.0, what="the parked query dropped at close")
        assert replies["parked"] == [] and first.is_alive()  # while the worker is still busy
        release.set()
        closing.join(timeout=30.0)
        first.join(timeout=30.0)
    finally:
        release.set()
        rt.close()
        probe.close()


def test_status_and_config_queryables_answer(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    got = []
    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("svc", zenoh_settings, instance="a", config=DemoConfig(horizon=50)) as rt, \
             ServiceRuntime("svc", zenoh_settings, instance="b"):
            rt.subscribe_queue(key, CommandMsg, got.append)
            pub = rt.publisher(key, CommandMsg)
            wait_for(lambda: pub.matched, what="subscriber match")
            for i in range(3):
                pub.put(cmd(cycle=i))
            wait_for(lambda: len(got) == 3, what="3 messages")
            statuses = wait_for(lambda: (s := query_status(probe, v, "svc")) and len(s) == 2 and s, what="2 statuses")
            a = next(s for s in statuses if s.instance == "a")
            assert (a.service, a.pid, a.published, a.received, a.rejected) == ("svc", os.getpid(), 3, 3, 0)
            assert {s.instance for s in query_status(probe, v)} == {"a", "b"}  # every service
            (reply,) = [r for r in get_replies(probe, topics.admin(v, "svc", "status"), format="json")
                        if json.loads(r.ok.payload.to_bytes())["instance"] == "a"]
            assert json.loads(reply.ok.payload.to_bytes())["published"] == 3
            configs = {}
            for r in get_replies(probe, topics.admin(v, "svc", "config")):
                body = json.loads(r.ok.payload.to_bytes())
                configs[body["instance"]] = body["config"]
            assert configs == {"a": {"horizon": 50, "ds": 1.0}, "b": None}
    finally:
        probe.close()


def test_admin_hook_runs_on_the_worker_and_reports_errors(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    threads = []

    def switch(req):
        threads.append(threading.current_thread().name)
        if req.parameters.get("name") == "nope":
            raise ValueError("unknown policy 'nope'")
        return {"policy": req.parameters["name"], "body": (req.payload or b"").decode()}

    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("decision", zenoh_settings) as rt:
            key = rt.add_admin("policy", switch)
            rt.add_admin("event", lambda req: AdminEventMsg(header=Header.for_cycle(0), service="decision",
                                                            instance=rt.instance, event="ping", detail={}))
            assert key == topics.admin(v, "decision", "policy")
            replies = wait_for(lambda: get_replies(probe, key, name="risk"), what="policy reply")
            assert json.loads(replies[0].ok.payload.to_bytes()) == {"policy": "risk", "body": ""}
            (r,) = query_admin(probe, key, parameters={"name": "cost"}, payload=b"now")
            assert json.loads(r.ok.payload.to_bytes()) == {"policy": "cost", "body": "now"}
            (err,) = get_replies(probe, key, name="nope")
            assert err.ok is None and "unknown policy" in err.err.payload.to_string()
            assert set(threads) == {"decision-worker"}
            (ev,) = wait_for(lambda: get_replies(probe, topics.admin(v, "decision", "event")), what="event reply")
            assert decode(ev.ok.payload.to_bytes(), AdminEventMsg).event == "ping"
    finally:
        probe.close()


def test_an_admin_query_of_another_run_is_refused_and_counted_and_one_of_this_run_answered(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    calls = []
    ours = zenoh_settings.model_copy(update={"run_id": "ours"})
    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("decision", ours) as rt:
            key = rt.add_admin("policy", lambda req: (calls.append(req.parameters.get("name")), {"ok": True})[-1])
            wait_for(lambda: query_admin(probe, key, parameters={"name": "any"}), what="a reply")  # no run: answered
            (refused,) = query_admin(probe, key, parameters={"name": "theirs"}, run_id="theirs")
            assert refused.ok is None and "foreign run theirs (this run ours)" in refused.err.payload.to_string()
            (status,) = query_admin(probe, topics.admin(v, "decision", "status"), run_id="theirs")
            assert status.ok is None
            assert query_status(probe, v, "decision", run_id="theirs") == []
            (answered,) = query_admin(probe, key, parameters={"name": "ours"}, run_id="ours")
            assert json.loads(answered.ok.payload.to_bytes()) == {"ok": True}
            assert calls[-1] == "ours" and "theirs" not in calls
            [diag] = query_status(probe, v, "decision", run_id="ours")
            assert diag.rejected_by_key[key] == 1 and diag.rejected_by_key[topics.admin(v, "decision", "status")] == 2
    finally:
        probe.close()


def test_a_queryable_answers_the_current_message_and_a_raw_publisher_sends_bytes_as_given(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    current = [cmd(cycle=1)]
    raws = []
    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("bridge", zenoh_settings) as rt, ServiceRuntime("rec", zenoh_settings) as rec:
            rt.queryable(topics.command(v), lambda: current[0])
            replies = wait_for(lambda: list(probe.get(topics.command(v), timeout=1.0)), what="query reply")
            assert decode(replies[0].ok.payload.to_bytes(), CommandMsg) == current[0]
            current[0] = cmd(cycle=2)  # answered as it is at the time of the query
            (reply,) = list(probe.get(topics.command(v), timeout=1.0))
            assert decode(reply.ok.payload.to_bytes(), CommandMsg).header.cycle == 2
            rec.subscribe_raw(f"fcp/{v}/ros/**", raws.append)
            put = rt.raw_publisher(f"fcp/{v}/ros/drive", express=True)
            wait_for(lambda: (put(b"\x00ros"), raws)[1], timeout=10.0, what="raw payload")
            assert raws[0].payload == b"\x00ros" and raws[0].key == f"fcp/{v}/ros/drive"
            assert rt.diagnostics().published == 0  # foreign payloads are not counted as messages
    finally:
        probe.close()


def test_token_loss_of_a_service_reaches_the_worker_and_peers_answer_json(zenoh_settings, wait_for):
    lost, threads = [], []

    def on_lost(instance: str) -> None:
        lost.append(instance)
        threads.append(threading.current_thread().name)

    with ServiceRuntime("decision", zenoh_settings, instance="watcher") as rt:
        rt.add_admin("policy", lambda req: {"instance": rt.instance, "epoch": 1})
        rt.on_token_lost("decision", on_lost)
        rt.start()
        other = ServiceRuntime("decision", zenoh_settings, instance="other")
        stranger = ServiceRuntime("tracker", zenoh_settings, instance="t1")
        try:
            other.add_admin("policy", lambda req: {"instance": "other", "epoch": 2})
            stranger.add_admin("policy", lambda req: b"not json")
            other.start()
            stranger.start()
            key = topics.admin(rt.namespace, "decision", "policy")
            states = wait_for(lambda: (s := rt.query_json(key)) and len(s) == 2 and s, what="two JSON states")
            assert sorted(s["instance"] for s in states) == ["other", "watcher"]
            assert rt.query_json(topics.admin(rt.namespace, "tracker", "policy")) == []  # not a JSON object
        finally:
            stranger.close()
            other.close()
        wait_for(lambda: lost, what="token loss")
        assert lost == ["other"] and threads == ["decision-worker"]  # the tracker's token is not watched


def test_spin_returns_on_request_stop(zenoh_settings):
    with ServiceRuntime("svc", zenoh_settings) as rt:
        threading.Timer(0.05, rt.request_stop).start()
        t0 = time.monotonic()
        rt.spin(timeout=10.0)
        assert time.monotonic() - t0 < 5.0
