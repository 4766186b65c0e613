"""Path Optimizer node over real Zenoh: Corridor(c) + scene + partition → LocalPath(c), warm-started."""

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, Header, LocalPathMsg, PartitionMsg
from composition.pipeline import PlannerConfig
from services.optimizer import core as optimizer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs

pytestmark = pytest.mark.integration


def test_local_path_matches_in_process_and_warm_starts(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    exp = inp.expected
    h = Harness(zenoh_settings)
    h.watch(topics.local_path(ns), LocalPathMsg)
    node = Node("optimizer", zenoh_settings, "--instance", "po1")
    ego_map = inp.objects.to_ego()

    def send_cycle(cycle: int) -> None:
        hdr = Header.for_cycle(cycle)
        h.put(topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(exp.scene, hdr, ego_map), wait_for)
        h.put(topics.partition(ns), PartitionMsg.from_partition(exp.partition, hdr, "dg-x", 2), wait_for)
        h.put(topics.corridor(ns), CorridorMsg.from_corridor(exp.corridor, hdr, "dg-x", 2), wait_for)

    try:
        h.start(node, wait_for=wait_for)
        h.await_status("optimizer", lambda d: d.notes == ["waiting for route", "waiting for vehicle params"],
                       wait_for, "waiting for its inputs")
        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("optimizer", lambda d: d.notes == [], wait_for, "inputs complete")

        send_cycle(1)
        first = h.await_cycle(topics.local_path(ns), 1, wait_for)
        np.testing.assert_allclose(first.d, exp.result.path.d, atol=1e-6, rtol=0)
        np.testing.assert_allclose(first.x, exp.result.path.x, atol=1e-6, rtol=0)
        assert first.status == exp.result.status.value
        assert (first.stop_s, first.governor, first.epoch) == (exp.corridor.first_blocked_s, "dg-x", 2)

        # Cycle 2 on the same inputs is warm-started from cycle 1's path, as Planner.step would be.
        send_cycle(2)
        second = h.await_cycle(topics.local_path(ns), 2, wait_for)
        config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle)
        solver = optimizer.make_solver(config.optimizer, inp.state.vehicle.to_vehicle(), exp.scene.grid.n,
                                       exp.scene.grid.ds)
        ref = inp.route.to_reference_path()
        warm = optimizer.plan_path(solver, exp.scene, exp.partition, exp.corridor, ref, exp.result.path)
        np.testing.assert_allclose(second.d, warm.path.d, atol=1e-6, rtol=0)

        keys = (topics.reference(ns), topics.vehicle_state(ns), topics.frenet_obstacles(ns),
                topics.partition(ns), topics.corridor(ns))
        for k in keys:
            h.await_rejected("optimizer", k, wait_for)
        send_cycle(3)
        assert h.await_cycle(topics.local_path(ns), 3, wait_for).header.source == "optimizer"
        assert node.stop() == 0
    finally:
        node.stop()
        h.close()


def test_a_paused_optimizer_plans_every_corridor_and_a_starved_one_skips_to_the_newest(zenoh_settings, wait_for,
                                                                                      tmp_path):
    inp = scenario_inputs(cycle=1)
    ns, exp = zenoh_settings.namespace, inp.expected
    config = tmp_path / "optimizer.json"
    config.write_text(json.dumps({"solver": "ipopt"}))  # IPOPT: several times slower a plan than the test sends
    h = Harness(zenoh_settings)
    h.watch(topics.local_path(ns), LocalPathMsg)
    node = Node("optimizer", zenoh_settings, "--instance", "po2", "--config", str(config))
    ego_map = inp.objects.to_ego()
    corridor_key = topics.corridor(ns)

    def send_cycle(cycle: int) -> None:
        hdr = Header.for_cycle(cycle)
        h.put(topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(exp.scene, hdr, ego_map), wait_for)
        h.put(topics.partition(ns), PartitionMsg.from_partition(exp.partition, hdr, "dg-x", 2), wait_for)
        h.put(corridor_key, CorridorMsg.from_corridor(exp.corridor, hdr, "dg-x", 2), wait_for)

    def dropped() -> int:
        return h.await_status("optimizer", lambda d: True, wait_for, "answering").dropped_by_key.get(corridor_key, 0)

    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("optimizer", lambda d: d.notes == [], wait_for, "inputs complete")
        # A hiccup: the process paused while eight cycles come at 50 Hz; on waking it plans each of them
        os.kill(node.proc.pid, signal.SIGSTOP)
        try:
            for cycle in range(1, 9):
                send_cycle(cycle)
                time.sleep(0.02)
            time.sleep(0.5)
        finally:
            os.kill(node.proc.pid, signal.SIGCONT)
        for cycle in range(1, 9):
            h.await_cycle(topics.local_path(ns), cycle, wait_for)
        assert dropped() == 0
        # Starved: 200 cycles a second for 3 s, several times what it plans
        cycle, start = 8, time.monotonic()
        while time.monotonic() < start + 3.0:
            cycle += 1
            send_cycle(cycle)
            time.sleep(max(0.0, start + 0.005 * (cycle - 8) - time.monotonic()))
        last = cycle
        wait_for(lambda: any(m.header.cycle >= last - 10 for m in h.got(topics.local_path(ns))), timeout=30.0,
                 what="a path of one of the newest cycles")
        assert dropped() > 0
        # at 20 Hz again it keeps up: every cycle planned. First the flood's last corridors drain (one more cycle,
        # sent once they have, comes back), so that what is counted from here is the 20 Hz cycles' alone
        time.sleep(1.0)
        send_cycle(last + 1)
        h.await_cycle(topics.local_path(ns), last + 1, wait_for)
        before = dropped()
        for c in range(last + 2, last + 7):
            send_cycle(c)
            h.await_cycle(topics.local_path(ns), c, wait_for)
            time.sleep(0.05)
        assert dropped() == before
        assert node.stop() == 0
        log = node.proc.stderr.read()
        assert "planning only the newest" in log, log
    finally:
        node.stop()
        h.close()
