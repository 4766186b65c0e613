"""The four stage nodes chained over real Zenoh give Planner.step's path for the same frame."""

import sys
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, LocalPathMsg, PartitionMsg

sys.path.insert(0, str(Path(__file__).resolve().parent))
from node_helpers import Harness, Node, scenario_inputs

pytestmark = pytest.mark.integration

STAGES = ("perception_proc", "decision", "bounds", "optimizer")


def test_chain_matches_in_process_planner(zenoh_settings, wait_for):
    cycle = 42
    inp = scenario_inputs(cycle)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    for key, model in ((topics.frenet_obstacles(ns), FrenetObstaclesMsg), (topics.partition(ns), PartitionMsg),
                       (topics.corridor(ns), CorridorMsg), (topics.local_path(ns), LocalPathMsg)):
        h.watch(key, model)
    nodes = [Node(name, zenoh_settings, "--instance", f"{name}-1") for name in STAGES]
    try:
        h.start(*nodes, wait_for=wait_for)
        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        for name in STAGES:
            h.await_status(name, lambda d: d.notes == [], wait_for, "inputs complete")
        h.put(topics.objects(ns), inp.objects, wait_for)

        path = h.await_cycle(topics.local_path(ns), cycle, wait_for)
        want = inp.expected.result.path
        np.testing.assert_allclose(path.d, want.d, atol=1e-6, rtol=0)
        np.testing.assert_allclose(path.s, want.s, atol=1e-9, rtol=0)
        assert path.status == inp.expected.result.status.value
        assert path.stop_s == inp.expected.corridor.first_blocked_s
        assert (path.governor, path.epoch) == ("decision-1", 1)
        # Every stage carried the cycle id forward, and each produced exactly one message for it.
        for key, source in ((topics.frenet_obstacles(ns), "perception_proc"), (topics.partition(ns), "decision"),
                            (topics.corridor(ns), "bounds"), (topics.local_path(ns), "optimizer")):
            got = wait_for(lambda k=key: h.got(k), what=f"a message on {key}")
            assert [(m.header.cycle, m.header.source) for m in got] == [(cycle, source)]
        assert h.got(topics.partition(ns))[0].to_partition() == inp.expected.partition
        assert [n.stop() for n in nodes] == [0] * len(nodes)
    finally:
        for node in nodes:
            node.stop()
        h.close()
