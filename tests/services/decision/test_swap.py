"""Live policy switch and governor hand-over over real Zenoh (decision node subprocesses, `fcp swap`)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from common import topics
from common.messages import AdminEventMsg, CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg
from common.transport import list_alive, query_admin
from services.decision.handover import Governorship, Rank, Role

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import REPO, TIMEOUT, Harness, Node, scenario_inputs, two_gap_scene


# -- the protocol's ranks, without Zenoh --------------------------------------------------
def test_governorship_takes_over_above_every_epoch_seen_and_yields_once_bounds_follows_a_higher_rank():
    g = Governorship("b")
    assert g.role is Role.JOINING and not g.active
    g.saw_epoch(3)  # a corridor of an epoch-3 governor
    g.saw_partition(2, "a")  # joining: nothing to yield
    assert g.take_over() == 4 and g.active
    assert g.saw_corridor(4, "a", 10) is None  # same epoch, lower instance id: "b" keeps governing
    g.saw_partition(4, "c")
    assert g.active and g.publishes(11)  # a higher rank publishes, but bounds does not follow it yet
    assert g.saw_corridor(4, "c", 12) == Rank(4, "c") and g.role is Role.STANDBY
    assert g.publishes(11) and not g.publishes(12)  # still decides the cycles before the switch
    assert g.lost("a") is False  # not the governor it yielded to
    assert g.lost("c") is True
    assert g.take_over() == 5 and g.publishes(12)


def _policy(h: Harness, wait_for, **params: str) -> list:
    replies = query_admin(h.rt.session, topics.admin(h.ns, "decision", "policy"), parameters=params or None,
                          timeout=TIMEOUT)
    return replies


def _ok(replies) -> list[dict]:
    return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def _scene(inp, cycle: int) -> FrenetObstaclesMsg:
    return two_gap_scene(inp, cycle)


def _bounds(h: Harness, cycle: int, wait_for) -> None:
    """Play the bounds stage for `cycle`: a corridor of the highest-ranked partition received for it
    (the old governor steps down when it sees a corridor of a higher rank)."""
    ranks = [(m.epoch, m.governor) for m in h.got(topics.partition(h.ns)) if m.header.cycle == cycle]
    if ranks:
        epoch, governor = max(ranks)
        h.put(topics.corridor(h.ns), CorridorMsg(header=Header.for_cycle(cycle), s=[0.0], d_lb=[-1.0], d_ub=[1.0],
                                                 blocked=[False], governor=governor, epoch=epoch), wait_for)


def test_policy_switch_from_the_next_cycle_and_unknown_policy_changes_nothing(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.partition(ns), PartitionMsg)
    h.watch(topics.events(ns, "decision"), AdminEventMsg)
    node = Node("decision", zenoh_settings, "--instance", "dg-a")
    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("decision", lambda d: d.notes == [], wait_for, "governing")
        h.put(topics.frenet_obstacles(ns), _scene(inp, 1), wait_for)
        first = h.await_cycle(topics.partition(ns), 1, wait_for)
        assert (first.policy, first.upper, first.governor, first.epoch) == ("cost", ["ped"], "dg-a", 1)

        [reply] = _ok(_policy(h, wait_for, policy="risk"))
        assert (reply["old"], reply["new"], reply["instance"], reply["role"]) == ("cost", "risk", "dg-a", "active")
        h.put(topics.frenet_obstacles(ns), _scene(inp, 2), wait_for)
        second = h.await_cycle(topics.partition(ns), 2, wait_for)
        # the new policy decides from this cycle on, but a side already taken is a commitment (SideKeeper):
        # the pedestrian keeps the side the cost policy gave it instead of becoming a risk
        assert (second.policy, second.upper, second.risk, second.governor, second.epoch) == (
            "risk", ["ped"], [], "dg-a", 1)
        event = wait_for(lambda: [e for e in h.got(topics.events(ns, "decision")) if e.event == "policy"],
                         what="policy event")[0]
        assert (event.instance, event.detail["old"], event.detail["new"]) == ("dg-a", "cost", "risk")

        [bad] = _policy(h, wait_for, policy="greedy")
        assert bad.ok is None and b"unknown decision policy" in bad.err.payload.to_bytes()
        assert [s["policy"] for s in _ok(_policy(h, wait_for))] == ["risk"]
        h.put(topics.frenet_obstacles(ns), _scene(inp, 3), wait_for)
        assert h.await_cycle(topics.partition(ns), 3, wait_for).policy == "risk"

        # the CLI: the same query, old and new policy in its JSON
        cli = subprocess.run([sys.executable, "-m", "cli.main", "swap", "decision", "hysteresis", "--json",
                              "--connect", zenoh_settings.connect[0], "--namespace", ns],
                             capture_output=True, text=True, cwd=REPO, timeout=60, check=False)
        assert cli.returncode == 0, cli.stderr
        out = json.loads(cli.stdout)
        assert (out["old"], out["new"], out["replace"]) == ("risk", "hysteresis", False)
        cli = subprocess.run([sys.executable, "-m", "cli.main", "swap", "decision", "greedy",
                              "--connect", zenoh_settings.connect[0], "--namespace", ns],
                             capture_output=True, text=True, cwd=REPO, timeout=60, check=False)
        assert cli.returncode != 0 and "unknown decision policy" in cli.stderr
        assert [s["policy"] for s in _ok(_policy(h, wait_for))] == ["hysteresis"]
        assert node.stop() == 0
    finally:
        node.stop()
        h.close()


def test_fcp_swap_of_another_run_changes_no_governor_of_this_run(zenoh_settings, wait_for):
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    node = Node("decision", zenoh_settings, "--instance", "dg-ours", "--run-id", "ours")
    try:
        h.start(node, wait_for=wait_for)

        def swap(policy: str, run: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "cli.main", "swap", "decision", policy, "--json",
                                   "--connect", zenoh_settings.connect[0], "--namespace", ns, "--run-id", run],
                                  capture_output=True, text=True, cwd=REPO, timeout=60, check=False)

        theirs = swap("risk", "theirs")
        assert theirs.returncode == 2 and "foreign run theirs (this run ours)" in theirs.stderr, theirs.stderr
        assert [s["policy"] for s in _ok(_policy(h, wait_for))] == ["cost"]
        [status] = wait_for(lambda: h.statuses("decision"), timeout=TIMEOUT, what="the governor's status")
        assert status.rejected_by_key[topics.admin(ns, "decision", "policy")] == 1
        ours = swap("risk", "ours")
        assert ours.returncode == 0, ours.stderr
        assert (json.loads(ours.stdout)["old"], json.loads(ours.stdout)["new"]) == ("cost", "risk")
        assert [s["policy"] for s in _ok(_policy(h, wait_for))] == ["risk"]
    finally:
        node.stop()
        h.close()


def test_second_governor_takes_over_and_the_first_stands_by_then_fails_over(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.partition(ns), PartitionMsg)
    h.watch(topics.events(ns, "decision"), AdminEventMsg)
    a = Node("decision", zenoh_settings, "--instance", "dg-a")
    b = None
    detached_log: Path | None = None
    try:
        h.start(a, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("decision", lambda d: d.notes == [], wait_for, "governing")
        cycle = 1
        h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
        assert h.await_cycle(topics.partition(ns), cycle, wait_for).epoch == 1

        b = Node("decision", zenoh_settings, "--instance", "dg-b", "--policy", "risk")
        h.start(b, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)  # the bridge sends it at 50 Hz
        wait_for(lambda: [d.notes for d in h.statuses("decision") if d.instance == "dg-b"] == [[]], timeout=TIMEOUT,
                 what="dg-b has vehicle params and governs")

        def roles() -> dict[str, tuple[str, int]]:
            return {s["instance"]: (s["role"], s["epoch"]) for s in _ok(_policy(h, wait_for))}

        wait_for(lambda: roles().get("dg-b", ("", 0))[0] == "active", timeout=TIMEOUT, what="dg-b governs")
        # until dg-a sees a corridor of dg-b (bounds switched) both publish
        while roles()["dg-a"][0] == "active":
            cycle += 1
            h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
            h.await_cycle(topics.partition(ns), cycle, wait_for, governor="dg-b")
            _bounds(h, cycle, wait_for)
        assert roles() == {"dg-a": ("standby", 1), "dg-b": ("active", 2)}
        cycle += 1
        h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
        got = h.await_cycle(topics.partition(ns), cycle, wait_for)
        assert (got.governor, got.epoch, got.policy, got.risk) == ("dg-b", 2, "risk", ["ped"])
        # only dg-b publishes now
        h.await_status("decision", lambda d: True, wait_for, "answering")
        assert [m.governor for m in h.got(topics.partition(ns)) if m.header.cycle == cycle] == ["dg-b"]
        events = {(e.instance, e.event) for e in h.got(topics.events(ns, "decision"))}
        assert {("dg-a", "take_over"), ("dg-b", "take_over"), ("dg-a", "handed_over")} <= events

        # an active governor refuses to stop; the standby takes over when the active one dies
        [refused] = [r for r in query_admin(h.rt.session, topics.admin(ns, "decision", "shutdown"),
                                            parameters={"instance": "dg-b"}, timeout=TIMEOUT) if r.ok is None]
        assert b"active governor" in refused.err.payload.to_bytes()
        b.proc.send_signal(signal.SIGKILL)
        b.proc.wait()
        wait_for(lambda: roles().get("dg-a") == ("active", 3), timeout=TIMEOUT, what="dg-a fails over at epoch 3")
        cycle += 1
        h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
        got = h.await_cycle(topics.partition(ns), cycle, wait_for)
        assert (got.governor, got.epoch, got.policy) == ("dg-a", 3, "cost")

        # `fcp swap --replace` starts a governor, it takes over, and the old one is stopped
        cli = subprocess.Popen([sys.executable, "-m", "cli.main", "swap", "decision", "hysteresis", "--replace",
                                "--json", "--timeout", "120", "--connect", zenoh_settings.connect[0], "--namespace", ns],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        # the new governor needs the vehicle params, and publishes once scenes come
        while cli.poll() is None:
            h.put(topics.vehicle_state(ns), inp.state, wait_for)
            _bounds(h, cycle, wait_for)  # the partitions of the previous cycle have arrived by now
            cycle += 1
            h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
            time.sleep(0.05)  # pacing the scenes like perception, not synchronisation
        cli_out, cli_err = cli.communicate()
        assert cli.returncode == 0, cli_err
        out = json.loads(cli_out)
        assert (out["old"]["instance"], out["new"]["epoch"], out["new"]["policy"]) == ("dg-a", 4, "hysteresis")
        assert out["old_stopped"] == "shutdown"
        assert not out["new"]["supervised"] and "started governor" in cli_err and "detached" in cli_err
        detached_log = Path(out["new"]["log"])
        assert detached_log.read_text().startswith(f"ready decision {out['new']['instance']}")
        assert a.proc.wait(timeout=TIMEOUT) == 0
        alive = {x.instance for x in list_alive(h.rt.session, ns) if x.service == "decision"}
        assert alive == {out["new"]["instance"]}
        cycle += 1
        h.put(topics.frenet_obstacles(ns), _scene(inp, cycle), wait_for)
        got = h.await_cycle(topics.partition(ns), cycle, wait_for)
        assert (got.governor, got.epoch, got.policy) == (out["new"]["instance"], 4, "hysteresis")
    finally:
        for n in (a, b):
            if n is not None:
                n.stop()
        for d in h.statuses("decision"):  # the governor `fcp swap --replace` started, detached
            if d.instance not in ("dg-a", "dg-b"):
                os.kill(d.pid, signal.SIGTERM)
        if detached_log is not None:
            detached_log.unlink(missing_ok=True)  # its log, in the system's temp folder
        h.close()
