"""The chaos observer over real Zenoh sessions on loopback: the timelines of its run only (another run's
commands and the garbage it puts itself are not in them), liveliness, and the services' diagnostics."""

from __future__ import annotations

import pytest

from common import topics
from common.messages import CommandMsg, Header
from common.transport import ServiceRuntime
from tools.chaos_timelines import Observer

pytestmark = pytest.mark.integration


def cmd(cycle: int, stop: bool = False) -> CommandMsg:
    return CommandMsg(header=Header.for_cycle(cycle), speed=1.0, accel=0.0, steer=0.0, stop=stop,
                      reason="stale path" if stop else "", path_cycle=cycle)


def test_the_timelines_are_of_the_observed_run_and_the_diagnostics_of_its_services(zenoh_settings, wait_for):
    v = zenoh_settings.namespace
    run = {r: zenoh_settings.model_copy(update={"run_id": r}) for r in ("run-a", "run-b")}
    obs = Observer(run["run-a"])
    try:
        with ServiceRuntime("tracker", run["run-a"], instance="t1", diag_period=0.1) as ours, \
                ServiceRuntime("tracker", run["run-b"], instance="t2", diag_period=0.1) as theirs:
            rx = ServiceRuntime("decision", run["run-a"], instance="d1", diag_period=0.1)
            rx.subscribe_queue(topics.command(v), CommandMsg, lambda m: None)
            for rt in (ours, theirs, rx):
                rt.start()
            mine, other = ours.publisher(topics.command(v), CommandMsg), theirs.publisher(topics.command(v), CommandMsg)
            wait_for(lambda: mine.matched and other.matched, what="the observer and the decision subscribed")
            mine.put(cmd(1))
            other.put(cmd(2))
            obs.put_raw(topics.command(v), b"\x00garbage")
            mine.put(cmd(3, stop=True))
            wait_for(lambda: len(obs.snapshot().commands) == 2, what="the two commands of run-a")
            commands = obs.snapshot().commands
            assert [(c.path_cycle, c.stop, c.reason) for c in commands] == [(1, False, ""), (3, True, "stale path")]
            assert commands[0].t_ns <= commands[1].t_ns
            # liveliness comes on its own channel: seen when it comes, not with the commands
            wait_for(lambda: obs.up_since("decision", 0) is not None and obs.instance_of("tracker") is not None,
                     what="the decision's and the trackers' liveliness tokens")
            assert obs.instance_of("tracker") in {"t1", "t2"}  # liveliness carries no run: the namespace tells
            assert obs.up_since("decision", 0, not_instance="d1") is None
            # the decision counted the garbage and the other run's command as rejected; run-b's tracker is not seen
            # each service's diagnostics come on their own period: waited for, both (run-b's tracker never)
            wait_for(lambda: obs.rejected().get("decision") == 2 and "tracker" in obs.rejected(),
                     what="the decision's rejections and the tracker's diagnostics")
            assert set(obs.rejected()) == {"tracker", "decision"}
            rx.close()
            final = obs.closing(["decision"], timeout=10.0)
            assert final["decision"].state == "closing" and final["decision"].instance == "d1"
    finally:
        obs.close()
