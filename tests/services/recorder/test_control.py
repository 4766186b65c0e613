"""The viewer's controls of a run: requests parsed, governors' states as parameters, and against a real governor
over Zenoh a policy switch through fcp swap's admin path, refusals, one change at a time, each call an AdminEvent."""

import json
import sys
import threading
from pathlib import Path

import pytest

from common import topics
from common.messages import AdminEventMsg
from common.transport import ServiceRuntime
from services.recorder.control import (
    EPOCH,
    GOVERNOR,
    INSTANCES,
    POLICY,
    RUN_ID,
    SWAP_POLICY,
    RequestError,
    RunControl,
    governor_parameters,
    policy_request,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import TIMEOUT, Harness, Node

RUN = "ours"


def test_a_request_names_one_known_policy():
    assert policy_request(b'{"policy": "risk"}') == "risk"


@pytest.mark.parametrize("payload, reason", [
    (b"risk", "malformed request: not JSON"),
    (b"\xff\xfe", "malformed request: not JSON"),
    (b'["risk"]', "malformed request"),
    (b"{}", "malformed request"),
    (b'{"policy": "risk", "force": true}', "malformed request"),
    (b'{"policy": "greedy"}', "unknown policy 'greedy'; known: cost, risk, hysteresis"),
    (b'{"policy": 3}', "unknown policy 3"),
])
def test_a_bad_request_says_what_is_wrong(payload, reason):
    with pytest.raises(RequestError, match=reason.replace("(", r"\(")):
        policy_request(payload)


def test_parameters_name_the_governor_that_decides_now_and_every_instance():
    states = [{"instance": "a", "policy": "cost", "epoch": 1, "role": "standby"},
              {"instance": "b", "policy": "risk", "epoch": 2, "role": "active"}]
    assert governor_parameters("r1", states) == {
        RUN_ID: "r1", POLICY: "risk", GOVERNOR: "b", EPOCH: 2,
        INSTANCES: ["a: standby, cost, epoch 1", "b: active, risk, epoch 2"]}
    assert governor_parameters("", []) == {RUN_ID: "", POLICY: "", GOVERNOR: "", EPOCH: 0, INSTANCES: []}


class _Viewer:
    """What the live server would show: status lines and parameter updates."""

    def __init__(self):
        self.said: list[tuple[str, str]] = []
        self.published: list[dict] = []

    def say(self, text: str, level: str) -> None:
        self.said.append((level, text))

    def publish(self, values: dict) -> None:
        self.published.append(values)


@pytest.mark.integration
def test_a_viewer_switches_this_runs_governors_and_is_refused_what_it_may_not_do(zenoh_settings, wait_for):
    ours = zenoh_settings.model_copy(update={"run_id": RUN})
    ns = ours.namespace
    h = Harness(ours)
    h.watch(topics.events(ns, "recorder"), AdminEventMsg)
    h.watch(topics.events(ns, "decision"), AdminEventMsg)
    gov = Node("decision", ours, "--run-id", RUN, "--instance", "dg-ours")
    other = Node("decision", zenoh_settings.model_copy(update={"run_id": "theirs"}), "--run-id", "theirs",
                 "--instance", "dg-theirs")
    viewer = _Viewer()
    rt = ServiceRuntime("recorder", ours, instance="rec")
    control = RunControl(rt, viewer.say, viewer.publish)
    try:
        h.start(gov, other, wait_for=wait_for)
        wait_for(lambda: control.parameters()[GOVERNOR] == "dg-ours", timeout=TIMEOUT, what="our governor active")
        assert control.parameters() == {RUN_ID: RUN, POLICY: "cost", GOVERNOR: "dg-ours", EPOCH: 1,
                                        INSTANCES: ["dg-ours: active, cost, epoch 1"]}  # theirs refused the query

        answer = control.call(SWAP_POLICY, b'{"policy": "risk"}', client=7)
        assert answer["ok"] and answer["text"] == "decision dg-ours (active, epoch 1): cost → risk"
        switched = [(s["instance"], s["old"], s["new"]) for s in answer["result"]["instances"]]
        assert switched == [("dg-ours", "cost", "risk")]
        assert control.parameters()[POLICY] == "risk"
        wait_for(lambda: viewer.published and viewer.published[-1][POLICY] == "risk", timeout=TIMEOUT,
                 what="the parameter update")
        policy_events = wait_for(lambda: [e for e in h.got(topics.events(ns, "decision")) if e.event == "policy"],
                                 timeout=TIMEOUT, what="the governor's policy event")
        assert [(e.instance, e.detail["new"]) for e in policy_events] == [("dg-ours", "risk")]  # not theirs

        bad = control.call(SWAP_POLICY, b'{"policy": "greedy"}', client=7)
        assert not bad["ok"] and "unknown policy 'greedy'" in bad["error"]
        assert viewer.said[-1] == ("error", f"swap_policy: {bad['error']}")
        assert control.set_parameters({EPOCH: 5, "speed": 3}, client=8)[EPOCH] == 1  # read-only, unknown: refused
        assert [t for _, t in viewer.said[-2:]] == [
            "set_parameters: decision.epoch is read-only",
            f"set_parameters: no parameter 'speed' (parameters: {RUN_ID}, {POLICY}, {GOVERNOR}, {EPOCH}, {INSTANCES})"]
        assert control.set_parameters({POLICY: "hysteresis"}, client=8)[POLICY] == "hysteresis"

        # one change at a time: while one holds the lock, another is refused at once, and the run goes on
        held, release = threading.Event(), threading.Event()

        def hold() -> None:
            with control._exclusive("hand_over risk"):
                held.set()
                release.wait(TIMEOUT)

        t = threading.Thread(target=hold)
        t.start()
        held.wait(TIMEOUT)
        busy = control.call(SWAP_POLICY, b'{"policy": "cost"}', client=9)
        release.set()
        t.join()
        assert not busy["ok"] and busy["error"].startswith("refused: hand_over risk is running")
        assert control.parameters()[POLICY] == "hysteresis"

        # every call, refused ones too, is an AdminEvent of the recorder's (what the MCAP log holds)
        key = topics.events(ns, "recorder")
        events = wait_for(lambda: len(h.got(key)) >= 6 and h.got(key), timeout=TIMEOUT, what="the recorder's events")
        assert [(e.event, e.detail["ok"], e.detail["client"]) for e in events] == [
            ("swap_policy", "true", "7"), ("swap_policy", "false", "7"), ("set_parameters", "false", "8"),
            ("set_parameters", "false", "8"), ("set_parameters", "true", "8"), ("swap_policy", "false", "9")]
        assert json.loads(events[0].detail["request"]) == {"policy": "risk"} and events[0].header.run == RUN
        assert gov.stop() == 0 and other.stop() == 0
    finally:
        control.close()
        rt.close()
        gov.stop()
        other.stop()
        h.close()
