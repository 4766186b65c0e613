"""The client side of a running system's queries, over real Zenoh sessions on loopback: admin queries that do not
wait for a dead queryable, JSON replies, and a data queryable's answer of one run."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from common import topics
from common.messages import CommandMsg, Header
from common.transport import ServiceRuntime, list_alive, open_session, query_admin, query_json, query_latest

pytestmark = pytest.mark.integration


def cmd(run: str, cycle: int) -> CommandMsg:
    header = Header(stamp_ns=1, seq=0, source="bridge", cycle=cycle, run=run)
    return CommandMsg(header=header, speed=1.0, accel=0.0, steer=0.0, stop=False, reason="", path_cycle=None)


def test_an_admin_query_expecting_n_replies_does_not_wait_for_a_queryable_that_never_answers(zenoh_settings,
                                                                                              wait_for):
    v = zenoh_settings.namespace
    key = topics.admin(v, "decision", "policy")
    held: list[zenoh.Query] = []  # a process that died with the query routed to it: no reply, no drop
    probe = open_session(zenoh_settings)
    mute = open_session(zenoh_settings)
    try:
        mute_queryable = mute.declare_queryable(key, held.append)
        with ServiceRuntime("decision", zenoh_settings) as rt:
            rt.add_admin("policy", lambda req: {"instance": rt.instance})
            rt.start()
            wait_for(lambda: ("decision", rt.instance) in {(a.service, a.instance) for a in list_alive(probe, v)},
                     what="the live runtime's liveliness token (declared after its queryable)")
            wait_for(lambda: query_admin(probe, key, timeout=0.3) and held, what="the mute queryable routed to")
            while held:
                held.pop().drop()
            t0 = time.monotonic()
            (reply,) = query_admin(probe, key, timeout=60.0, expect=1)
            assert json.loads(reply.ok.payload.to_bytes()) == {"instance": rt.instance}
            assert time.monotonic() - t0 < 30.0  # returned with the live reply, not at the timeout
            wait_for(lambda: held, what="the query routed to the mute queryable too")
        mute_queryable.undeclare()
    finally:
        for q in held:
            q.drop()
        mute.close()
        probe.close()


def test_query_latest_passes_over_another_runs_answer(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    ours_key, theirs_key = topics.command(v), topics.corridor(v)
    probe = open_session(zenoh_settings)
    try:
        with ServiceRuntime("bridge", zenoh_settings, instance="ours") as ours, \
                ServiceRuntime("bridge", zenoh_settings, instance="theirs") as theirs:
            ours.queryable(ours_key, lambda: cmd("run-a", 1))
            theirs.queryable(theirs_key, lambda: cmd("run-b", 2))
            wait_for(lambda: list(probe.get(ours_key, timeout=1.0)) and list(probe.get(theirs_key, timeout=1.0)),
                     what="both queryables answering")
            got = query_latest(probe, ours_key, CommandMsg, run_id="run-a", timeout=10.0)  # ends at the answer
            assert got is not None and (got.header.run, got.header.cycle) == ("run-a", 1)
            assert query_latest(probe, theirs_key, CommandMsg, run_id="run-a", timeout=10.0) is None
            other = query_latest(probe, theirs_key, CommandMsg, timeout=10.0)  # outside any run: every run's
            assert other is not None and other.header.run == "run-b"
            assert query_latest(probe, topics.partition(v), CommandMsg, timeout=0.5) is None  # nobody answers
    finally:
        probe.close()


def test_query_json_keeps_the_json_objects_of_the_run(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    key = topics.admin(v, "decision", "policy")
    probe = open_session(zenoh_settings)
    run = {r: zenoh_settings.model_copy(update={"run_id": r}) for r in ("run-a", "run-b")}
    try:
        with ServiceRuntime("decision", run["run-a"], instance="a") as a, \
                ServiceRuntime("decision", run["run-b"], instance="b") as b, \
                ServiceRuntime("decision", run["run-a"], instance="c") as c, \
                ServiceRuntime("decision", run["run-a"], instance="d") as d:
            a.add_admin("policy", lambda req: {"instance": "a"})
            b.add_admin("policy", lambda req: {"instance": "b"})
            c.add_admin("policy", lambda req: b"not json")
            d.add_admin("policy", lambda req: json.dumps([1, 2]).encode())  # JSON, but no object
            wait_for(lambda: len(query_admin(probe, key)) == 4, what="four answering instances")
            # a long timeout: the query ends once all four answered, a loaded machine's late answer is not missed
            assert query_json(probe, key, run_id="run-a", timeout=10.0) == [{"instance": "a"}]
            assert sorted(x["instance"] for x in query_json(probe, key, timeout=10.0)) == ["a", "b"]
    finally:
        probe.close()
