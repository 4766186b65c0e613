"""Decision Governor node over real Zenoh: FrenetObstacles(c) → Partition(c), per policy flag."""

import json
import sys
from pathlib import Path

import pytest

from common import topics
from common.messages import FrenetObstaclesMsg, Header, PartitionMsg
from services.decision import core as decision
from services.pipeline import PlannerConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs, two_gap_scene  # noqa: E402

pytestmark = pytest.mark.integration


def test_policies_partition_like_in_process_and_survive_garbage(zenoh_settings, wait_for, tmp_path):
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    cfg_file = tmp_path / "decision.json"
    cfg_file.write_text(json.dumps({"policy": "hysteresis"}))
    h = Harness(zenoh_settings)
    h.watch(topics.partition(ns), PartitionMsg)
    nodes = {
        "cost": Node("decision", zenoh_settings, "--instance", "dg-default"),
        "risk": Node("decision", zenoh_settings, "--instance", "dg-risk", "--policy", "risk"),
        "hysteresis": Node("decision", zenoh_settings, "--instance", "dg-cfg", "--config", str(cfg_file)),
    }
    governors = {"cost": "dg-default", "risk": "dg-risk", "hysteresis": "dg-cfg"}
    try:
        h.start(*nodes.values(), wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        wait_for(lambda: [d.notes for d in h.statuses("decision")] == [[]] * 3, timeout=8.0,
                 what="every decision node has vehicle params")

        ego = inp.state.vehicle.ego_shape()
        config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle).decision
        scenes = {1: FrenetObstaclesMsg.from_scene(inp.expected.scene, Header.for_cycle(1), inp.objects.to_ego()),
                  2: two_gap_scene(inp, cycle=2)}
        for cycle, scene_msg in scenes.items():
            h.put(topics.frenet_obstacles(ns), scene_msg, wait_for)
            for policy, gov in governors.items():
                got = h.await_cycle(topics.partition(ns), cycle, wait_for, governor=gov)
                want = decision.make_policy(config, policy).partition(scene_msg.to_scene(), ego)
                assert got.to_partition() == want
                assert (got.policy, got.epoch, got.header.source) == (policy, 1, "decision")
        # The flag matters: on the two-gap scene risk keeps the pedestrian as a risk term.
        assert h.await_cycle(topics.partition(ns), 2, wait_for, governor="dg-risk").risk == ["ped"]
        assert h.await_cycle(topics.partition(ns), 2, wait_for, governor="dg-default").upper == ["ped"]
        assert h.await_cycle(topics.partition(ns), 1, wait_for, governor="dg-default").to_partition() \
            == inp.expected.partition

        for k in (topics.frenet_obstacles(ns), topics.vehicle_state(ns)):
            h.await_rejected("decision", k, wait_for)
        h.put(topics.frenet_obstacles(ns), scenes[1].model_copy(update={"header": Header.for_cycle(3)}), wait_for)
        for gov in governors.values():
            h.await_cycle(topics.partition(ns), 3, wait_for, governor=gov)
        assert all(n.stop() == 0 for n in nodes.values())
    finally:
        for node in nodes.values():
            node.stop()
        h.close()


def test_unknown_policy_is_a_usage_error():
    from services.decision.node import main

    with pytest.raises(SystemExit) as exc:
        main(["--policy", "greedy"])
    assert exc.value.code == 2
