"""Boundary Generator node over real Zenoh: Partition(c) + FrenetObstacles(c) → Corridor(c)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg
from services.bounds import core as bounds
from services.decision import core as decision
from services.pipeline import PlannerConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs, two_gap_scene  # noqa: E402

pytestmark = pytest.mark.integration


def _assert_corridor(got: CorridorMsg, want) -> None:
    c = got.to_corridor()
    np.testing.assert_array_equal(c.s, want.s)
    np.testing.assert_array_equal(c.d_lb, want.d_lb)
    np.testing.assert_array_equal(c.d_ub, want.d_ub)
    np.testing.assert_array_equal(c.blocked, want.blocked)


def test_corridor_per_cycle_in_either_arrival_order(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.corridor(ns), CorridorMsg)
    node = Node("bounds", zenoh_settings)
    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("bounds", lambda d: d.notes == [], wait_for, "vehicle params")

        # Cycle 1: scene first, then partition (the usual order).
        ego_map = inp.objects.to_ego()
        h.put(topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(inp.expected.scene, Header.for_cycle(1),
                                                                         ego_map), wait_for)
        h.await_status("bounds", lambda d: d.received >= 2, wait_for, "scene received")
        part = PartitionMsg.from_partition(inp.expected.partition, Header.for_cycle(1), governor="dg-x", epoch=4)
        h.put(topics.partition(ns), part, wait_for)
        got = h.await_cycle(topics.corridor(ns), 1, wait_for)
        _assert_corridor(got, inp.expected.corridor)
        assert (got.governor, got.epoch, got.header.source) == ("dg-x", 4, "bounds")

        # Cycle 2: the partition overtakes its scene; the corridor follows once the scene is in.
        scene2 = two_gap_scene(inp, cycle=2)
        ego = inp.state.vehicle.ego_shape()
        config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle)
        p2 = decision.make_policy(config.decision).partition(scene2.to_scene(), ego)
        h.put(topics.partition(ns), PartitionMsg.from_partition(p2, Header.for_cycle(2), "dg-x", 4), wait_for)
        h.await_status("bounds", lambda d: d.received >= 3, wait_for, "early partition received")
        assert all(m.header.cycle != 2 for m in h.got(topics.corridor(ns)))
        h.put(topics.frenet_obstacles(ns), scene2, wait_for)
        _assert_corridor(h.await_cycle(topics.corridor(ns), 2, wait_for),
                         bounds.corridor(scene2.to_scene(), p2, ego, config.bounds))

        for k in (topics.frenet_obstacles(ns), topics.partition(ns), topics.vehicle_state(ns)):
            h.await_rejected("bounds", k, wait_for)
        h.put(topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(inp.expected.scene, Header.for_cycle(3),
                                                                         ego_map), wait_for)
        h.put(topics.partition(ns), part.model_copy(update={"header": Header.for_cycle(3)}), wait_for)
        _assert_corridor(h.await_cycle(topics.corridor(ns), 3, wait_for), inp.expected.corridor)
        assert node.stop() == 0
    finally:
        node.stop()
        h.close()
