"""The run observer over real Zenoh sessions on loopback (router fixture, multicast scouting off): a feed hands out
its run's messages of its type in order and counts, never raises on, another run's and invalid payloads; the
liveliness feed; the newest and the final Diagnostics of a run's instances."""

from __future__ import annotations

import pytest

from common import topics
from common.codec import decode
from common.messages import CommandMsg, CorridorMsg, Header
from common.transport import (
    DiagnosticsWatch,
    FeedCounts,
    RunObserver,
    ServiceRuntime,
    ZenohSettings,
    open_session,
)

pytestmark = pytest.mark.integration


def cmd(cycle: int) -> CommandMsg:
    return CommandMsg(header=Header.for_cycle(cycle), speed=1.0, accel=0.0, steer=0.0, stop=False, reason="",
                      path_cycle=None)


def runs(settings: ZenohSettings, *names: str) -> dict[str, ZenohSettings]:
    return {r: settings.model_copy(update={"run_id": r}) for r in names}


def test_a_feed_hands_out_its_runs_messages_in_order_and_counts_another_runs_and_invalid_ones(zenoh_settings,
                                                                                                wait_for):
    v = zenoh_settings.namespace
    key = topics.command(v)
    run = runs(zenoh_settings, "run-a", "run-b")
    with RunObserver.open(run["run-a"]) as obs, ServiceRuntime("tx", run["run-a"]) as tx_a, \
            ServiceRuntime("tx", run["run-b"]) as tx_b:
        commands = obs.feed(key, CommandMsg)
        corridors = obs.feed(key, CorridorMsg)  # the same key, another type: every payload is invalid for it
        ours, theirs = tx_a.publisher(key, CommandMsg), tx_b.publisher(key, CommandMsg)
        garbage = obs.session.declare_publisher(key)
        wait_for(lambda: ours.matched and theirs.matched and garbage.matching_status.matching,
                 what="the observer's subscriptions matched")
        sent = []
        for i in range(3):
            sent.append(ours.put(cmd(cycle=i)))
            theirs.put(cmd(cycle=10 + i))
        garbage.put(b"\x93not a message")
        taken = []
        wait_for(lambda: (taken.extend(commands.take()), len(taken) == 3 and commands.counts().invalid == 1
                          and commands.counts().foreign == 3)[1], what="three of ours, three of theirs, the garbage")
        assert [o.message for o in taken] == sent  # in the order sent, another run's dropped
        assert commands.counts() == FeedCounts(taken=3, invalid=1, foreign=3)
        for o in taken:
            assert o.key == key and o.message.header.run == "run-a"
            assert decode(o.payload, CommandMsg) == o.message
            assert o.arrival_ns >= o.message.header.stamp_ns  # one machine's clock
        assert commands.take() == []  # handed out once
        wait_for(lambda: (corridors.take() == [], corridors.counts().invalid == 7)[1],  # judged when taken
                 what="every payload invalid as a corridor")
        assert corridors.counts() == FeedCounts(taken=0, invalid=7, foreign=0)
        garbage.undeclare()


def test_the_alive_feed_sees_the_tokens_already_there_and_the_changes(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    early = ServiceRuntime("svc", zenoh_settings, instance="early")
    try:
        early.start()
        with RunObserver.open(runs(zenoh_settings, "run-a")["run-a"]) as obs:
            alive = obs.alive(v)
            changes = []
            wait_for(lambda: (changes.extend(alive.take()), changes)[1], what="the token already there")
            assert [(c.service, c.instance, c.up) for c in changes] == [("svc", "early", True)]
            with ServiceRuntime("svc", zenoh_settings, instance="late") as late:
                late.start()
                wait_for(lambda: (changes.extend(alive.take()), len(changes) == 2)[1], what="the new token")
            wait_for(lambda: (changes.extend(alive.take()), len(changes) == 3)[1], what="the token gone")
            assert [(c.instance, c.up) for c in changes[1:]] == [("late", True), ("late", False)]
            assert changes[0].t_ns <= changes[1].t_ns <= changes[2].t_ns
    finally:
        early.close()


def test_the_diagnostics_watch_keeps_its_runs_newest_and_waits_for_the_newest_instance_to_close(zenoh_settings,
                                                                                                  wait_for):
    run = runs(zenoh_settings, "run-a", "run-b")
    with RunObserver.open(run["run-a"]) as obs:
        watch = DiagnosticsWatch(obs, zenoh_settings.namespace)
        first = ServiceRuntime("svc", run["run-a"], instance="first", diag_period=0.1)
        second = ServiceRuntime("svc", run["run-a"], instance="second", diag_period=0.1)
        other = ServiceRuntime("svc", run["run-b"], instance="other", diag_period=0.1)
        try:
            for rt in (first, second, other):
                rt.start()
            wait_for(lambda: set(watch.latest()) == {("svc", "first"), ("svc", "second")}, what="both of run-a")
            first.close()
            wait_for(lambda: watch.latest()[("svc", "first")].state == "closing", what="the first's final counters")
            assert watch.closed(["svc"], timeout=0.3) == {}  # the newest instance, the second, still runs
            second.close()
            done = watch.closed(["svc", "never"], timeout=10.0)
            assert list(done) == ["svc"]  # a name without a closed instance is left out
            assert [d.instance for d in done["svc"]] == ["first", "second"]  # oldest first
            assert all(d.state == "closing" and d.header.run == "run-a" for d in done["svc"])
            assert ("svc", "other") not in watch.latest()
        finally:
            for rt in (first, second, other):
                rt.close()


def test_an_observer_watches_one_run_and_leaves_a_session_it_was_given_open(zenoh_settings):
    with pytest.raises(ValueError, match="run id"):
        RunObserver.open(zenoh_settings)  # outside any run: nothing to tell runs apart by
    probe = open_session(zenoh_settings)
    try:
        obs = RunObserver(probe, "run-a")
        obs.feed(topics.command(zenoh_settings.namespace), CommandMsg)
        obs.close()
        obs.close()  # idempotent
        assert not probe.is_closed()
    finally:
        probe.close()
