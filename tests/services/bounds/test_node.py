"""Boundary Generator node over real Zenoh: Partition(c) + FrenetObstacles(c) → Corridor(c)."""

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg
from composition.pipeline import PlannerConfig
from services.bounds import core as bounds
from services.decision import core as decision

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs, two_gap_scene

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
        ego = inp.state.vehicle.to_vehicle()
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


def test_follows_the_highest_governor_holds_then_closes_the_corridor_and_resumes(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    timeout = 1.5
    h = Harness(zenoh_settings)
    h.watch(topics.corridor(ns), CorridorMsg)
    node = Node("bounds", zenoh_settings, "--governor-timeout", str(timeout))
    ego_map = inp.objects.to_ego()
    ego = inp.state.vehicle.to_vehicle()
    config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle)

    def scene(cycle: int) -> FrenetObstaclesMsg:
        return FrenetObstaclesMsg.from_scene(inp.expected.scene, Header.for_cycle(cycle), ego_map)

    def partition(cycle: int, governor: str, epoch: int) -> PartitionMsg:
        return PartitionMsg.from_partition(inp.expected.partition, Header.for_cycle(cycle), governor, epoch)

    def corridors(cycle: int) -> list[CorridorMsg]:
        return [m for m in h.got(topics.corridor(ns)) if m.header.cycle == cycle]

    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("bounds", lambda d: d.notes == [], wait_for, "vehicle params")
        h.put(topics.frenet_obstacles(ns), scene(1), wait_for)
        h.put(topics.partition(ns), partition(1, "g1", 2), wait_for)
        got = h.await_cycle(topics.corridor(ns), 1, wait_for)
        assert (got.governor, got.epoch, got.partition_cycle) == ("g1", 2, None)

        # a lower rank is ignored, the active governor's partition of the same cycle is used
        h.put(topics.frenet_obstacles(ns), scene(2), wait_for)
        h.put(topics.partition(ns), partition(2, "g0", 1), wait_for)
        h.put(topics.partition(ns), partition(2, "g1", 2), wait_for)
        assert h.await_cycle(topics.corridor(ns), 2, wait_for).governor == "g1"
        # a higher rank takes over; the old governor's partitions of that cycle and later are ignored
        h.put(topics.frenet_obstacles(ns), scene(3), wait_for)
        silent_since = time.time_ns()  # g2's last partition goes out now: bounds' silence clock starts later
        h.put(topics.partition(ns), partition(3, "g2", 3), wait_for)
        h.put(topics.partition(ns), partition(3, "g1", 2), wait_for)
        h.put(topics.partition(ns), partition(4, "g1", 2), wait_for)
        assert h.await_cycle(topics.corridor(ns), 3, wait_for).governor == "g2"
        h.await_status("bounds", lambda d: d.received >= 9, wait_for, "every partition received")

        # g2 falls silent: cycle 4 onwards are held on g2's partition of cycle 3, then closed
        cycle = 4
        h.put(topics.frenet_obstacles(ns), scene(cycle), wait_for)

        def closed() -> CorridorMsg | None:
            return next((c for c in h.got(topics.corridor(ns)) if c.governor == ""), None)

        give_up = time.monotonic() + timeout + 10.0
        while closed() is None:  # perception goes on at 20 Hz
            cycle += 1
            h.put(topics.frenet_obstacles(ns), scene(cycle), wait_for)
            time.sleep(0.05)
            assert time.monotonic() < give_up, "the corridor never closed"
        first_closed = closed()
        # by now every corridor of cycles 2 and 3 is in: g1's partitions of cycle 3 and 4 made none
        assert [(c.governor, c.epoch) for c in corridors(3)] == [("g2", 3)]
        assert corridors(2) == [corridors(2)[0]]  # one corridor per cycle
        held = [c for c in h.got(topics.corridor(ns)) if 4 <= c.header.cycle < first_closed.header.cycle]
        assert held and all((c.governor, c.epoch, c.partition_cycle) == ("g2", 3, 3) for c in held)
        want = bounds.corridor(inp.expected.scene, inp.expected.partition, ego, config.bounds)
        np.testing.assert_array_equal(held[0].d_lb, want.d_lb)
        assert all(first_closed.blocked) and first_closed.partition_cycle is None
        np.testing.assert_array_equal(first_closed.d_lb, want.d_lb)  # the stopping car keeps clear of g2's obstacles
        assert first_closed.header.stamp_ns - silent_since > timeout * 1e9
        notes = h.await_status("bounds", lambda d: bool(d.notes), wait_for, "a note").notes
        assert "corridor closed" in notes[0]

        # a governor that comes back, even at a lower epoch, resumes normal corridors
        cycle += 1
        h.put(topics.frenet_obstacles(ns), scene(cycle), wait_for)
        h.put(topics.partition(ns), partition(cycle, "g0", 1), wait_for)
        got = h.await_cycle(topics.corridor(ns), cycle, wait_for, governor="g0")
        _assert_corridor(got, inp.expected.corridor)
        assert not any(got.blocked) and got.partition_cycle is None
        h.await_status("bounds", lambda d: d.notes == [], wait_for, "notes cleared")
        assert node.stop() == 0
    finally:
        node.stop()
        h.close()
