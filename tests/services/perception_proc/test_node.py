"""Data Processor node over real Zenoh: ObjectList(c) → FrenetObstacles(c), same numbers as in-process."""

import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common import topics
from common.codec import encode
from common.messages import FrenetObstaclesMsg, Header

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs

pytestmark = pytest.mark.integration


def _assert_same_scene(msg: FrenetObstaclesMsg, expected) -> None:
    scene = msg.to_scene()
    assert scene.grid == expected.grid and scene.road == expected.road
    assert scene.ego == expected.ego
    assert [o.id for o in scene.obstacles] == [o.id for o in expected.obstacles]
    for got, want in zip(scene.obstacles, expected.obstacles, strict=True):
        np.testing.assert_array_equal(got.outline, want.outline)
        assert (got.s, got.d, got.dynamic) == (want.s, want.d, want.dynamic)


def test_waits_for_inputs_then_processes_and_rejects_garbage(zenoh_settings, wait_for):
    inp = scenario_inputs(cycle=7)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.frenet_obstacles(ns), FrenetObstaclesMsg)
    node = Node("perception_proc", zenoh_settings, "--instance", "dp1")
    try:
        h.start(node, wait_for=wait_for)
        assert node.instance == "dp1"
        # Objects before the route and vehicle params: skipped, and the notes say why.
        h.put(topics.objects(ns), inp.objects.model_copy(update={"header": Header.for_cycle(6)}), wait_for)
        h.await_status("perception_proc", lambda d: d.received >= 1, wait_for, "objects received")
        assert h.status("perception_proc").notes == ["waiting for route", "waiting for vehicle params"]

        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("perception_proc", lambda d: d.notes == [], wait_for, "inputs complete")
        h.put(topics.objects(ns), inp.objects, wait_for)
        out = h.await_cycle(topics.frenet_obstacles(ns), 7, wait_for)
        assert out.header.source == "perception_proc"
        _assert_same_scene(out, inp.expected.scene)
        assert (out.ego.x, out.ego.y, out.ego.yaw) == (inp.objects.ego.x, inp.objects.ego.y, inp.objects.ego.yaw)
        assert all(m.header.cycle != 6 for m in h.got(topics.frenet_obstacles(ns)))

        for k in (topics.objects(ns), topics.reference(ns), topics.vehicle_state(ns)):
            h.await_rejected("perception_proc", k, wait_for)
        h.put(topics.objects(ns), inp.objects.model_copy(update={"header": Header.for_cycle(8)}), wait_for)
        _assert_same_scene(h.await_cycle(topics.frenet_obstacles(ns), 8, wait_for), inp.expected.scene)
        assert node.proc.poll() is None
        assert node.stop() == 0  # SIGTERM: a clean exit
    finally:
        node.stop()
        h.close()


def test_late_join_asks_the_route_queryable(zenoh_settings, wait_for):
    """No route is published: the node gets it from the bridge's queryable when it starts."""
    inp = scenario_inputs(cycle=3)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.frenet_obstacles(ns), FrenetObstaclesMsg)
    asked = []

    def answer(query: zenoh.Query) -> None:
        asked.append(1)
        query.reply(topics.reference(ns), encode(inp.route))

    queryable = h.rt.session.declare_queryable(topics.reference(ns), answer)
    node = Node("perception_proc", zenoh_settings)
    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("perception_proc", lambda d: d.notes == [], wait_for, "inputs complete")
        assert asked
        h.put(topics.objects(ns), inp.objects, wait_for)
        _assert_same_scene(h.await_cycle(topics.frenet_obstacles(ns), 3, wait_for), inp.expected.scene)
    finally:
        node.stop()
        queryable.undeclare()
        h.close()


def test_bad_flags_exit_2(tmp_path):
    from services.perception_proc.node import main

    bad = tmp_path / "c.json"
    bad.write_text('{"ds": -1}')
    for argv in (["--config", str(bad)], ["--instance", "a/b"], ["--mode", "bogus"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
