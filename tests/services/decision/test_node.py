"""Decision Governor node over real Zenoh: FrenetObstacles(c) → Partition(c), per policy flag."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.messages import CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg
from common.model import Corridor
from composition.pipeline import PlannerConfig
from services.decision import core as decision
from services.decision.cycle import SideKeeper

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from node_helpers import Harness, Node, scenario_inputs, two_gap_scene

pytestmark = pytest.mark.integration


def test_policies_partition_like_in_process_and_survive_garbage(zenoh_settings, wait_for, tmp_path):
    # One namespace per governor: governors sharing a namespace hand over to each other (test_swap.py).
    inp = scenario_inputs(cycle=1)
    cfg_file = tmp_path / "decision.json"
    cfg_file.write_text(json.dumps({"policy": "hysteresis"}))
    flags = {"cost": ("--instance", "dg-default"), "risk": ("--instance", "dg-risk", "--policy", "risk"),
             "hysteresis": ("--instance", "dg-cfg", "--config", str(cfg_file))}
    governors = {"cost": "dg-default", "risk": "dg-risk", "hysteresis": "dg-cfg"}
    settings = {p: zenoh_settings.model_copy(update={"namespace": f"{zenoh_settings.namespace}-{p}"}) for p in flags}
    hs = {p: Harness(s) for p, s in settings.items()}
    for p, h in hs.items():
        h.watch(topics.partition(h.ns), PartitionMsg)
    nodes = {p: Node("decision", settings[p], *flags[p]) for p in flags}
    try:
        for p, h in hs.items():
            h.start(nodes[p], wait_for=wait_for)
            h.put(topics.vehicle_state(h.ns), inp.state, wait_for)
        for p, h in hs.items():
            h.await_status("decision", lambda d: d.notes == [], wait_for, "vehicle params, governing")

        ego = inp.state.vehicle.to_vehicle()
        config = PlannerConfig.for_vehicle(inp.scenario.ego.vehicle).decision
        scenes = {1: FrenetObstaclesMsg.from_scene(inp.expected.scene, Header.for_cycle(1), inp.objects.to_ego()),
                  2: two_gap_scene(inp, cycle=2)}
        # the node runs the same per-cycle rule as the in-process pipeline (services/decision/cycle.py)
        keepers = {policy: SideKeeper(decision.make_policy(config, policy), config, ego) for policy in governors}
        for cycle, scene_msg in scenes.items():
            for policy, gov in governors.items():
                h = hs[policy]
                h.put(topics.frenet_obstacles(h.ns), scene_msg, wait_for)
                got = h.await_cycle(topics.partition(h.ns), cycle, wait_for, governor=gov)
                want = keepers[policy].partition(scene_msg.to_scene(), now=0.1 * cycle)
                assert got.to_partition() == want
                assert (got.policy, got.epoch, got.header.source) == (policy, 1, "decision")
        # The flag matters: on the two-gap scene risk keeps the pedestrian as a risk term.
        assert hs["risk"].await_cycle(topics.partition(hs["risk"].ns), 2, wait_for).risk == ["ped"]
        assert hs["cost"].await_cycle(topics.partition(hs["cost"].ns), 2, wait_for).upper == ["ped"]
        assert hs["cost"].await_cycle(topics.partition(hs["cost"].ns), 1, wait_for).to_partition() \
            == inp.expected.partition

        h = hs["cost"]
        for k in (topics.frenet_obstacles(h.ns), topics.vehicle_state(h.ns)):
            h.await_rejected("decision", k, wait_for)
        h.put(topics.frenet_obstacles(h.ns), scenes[1].model_copy(update={"header": Header.for_cycle(3)}), wait_for)
        h.await_cycle(topics.partition(h.ns), 3, wait_for, governor="dg-default")
        assert all(n.stop() == 0 for n in nodes.values())
    finally:
        for node in nodes.values():
            node.stop()
        for h in hs.values():
            h.close()


def _over_the_pedestrian(scene_msg: FrenetObstaclesMsg, governor: str, closed: bool) -> CorridorMsg:
    """A corridor passing above the two-gap scene's pedestrian, from its d_max + 0.2 m to the road's left edge:
    of `governor`, or ("") closed by bounds (every knot blocked)."""
    scene = scene_msg.to_scene()
    s = scene.grid.s0 + scene.grid.ds * np.arange(scene.grid.n)
    d_lb, d_ub = np.full_like(s, scene.static[0].d_max + 0.2), np.full_like(s, scene.road.left)
    corridor = Corridor(s=s, d_lb=d_lb, d_ub=d_ub, blocked=np.full(s.shape, closed))
    # epoch 0: a governor ranked below the new one (epoch 1), which would otherwise stand down for it
    return CorridorMsg.from_corridor(corridor, Header.for_cycle(1), governor=governor, epoch=0)


@pytest.mark.parametrize(("corridor_of", "decided_before", "side"), [
    ("", False, "lower"), ("dg-old", False, "lower"), ("", True, "upper")],
    ids=["closed by bounds", "another governor's", "closed, once deciding"])
def test_a_governor_started_after_another_holds_the_sides_of_the_corridor_it_finds(
        zenoh_settings, wait_for, corridor_of, decided_before, side):
    """Deciding afresh the cost policy passes the pedestrian of the two-gap scene on its right (UPPER); a
    corridor that passes above it, of another governor or closed by bounds after the old governor fell
    silent (bounds keeps the last partition's bounds), makes a new governor hold LOWER. A closed corridor
    speaks only to a governor yet to decide: one that has published a partition keeps to its own rule."""
    inp = scenario_inputs(cycle=1)
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    h.watch(topics.partition(ns), PartitionMsg)
    node = Node("decision", zenoh_settings, "--instance", "dg-new")
    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.await_status("decision", lambda d: d.notes == [], wait_for, "vehicle params, governing")
        received = 1
        if decided_before:  # a first partition, of a scene without the pedestrian
            h.put(topics.frenet_obstacles(ns), FrenetObstaclesMsg.from_scene(
                inp.expected.scene, Header.for_cycle(1), inp.objects.to_ego()), wait_for)
            h.await_cycle(topics.partition(ns), 1, wait_for, governor="dg-new")
            received += 1
        scene_msg = two_gap_scene(inp, cycle=2)
        h.put(topics.corridor(ns), _over_the_pedestrian(scene_msg, corridor_of, closed=not corridor_of), wait_for)
        h.await_status("decision", lambda d: d.received > received, wait_for, "the corridor received")
        h.put(topics.frenet_obstacles(ns), scene_msg, wait_for)
        got = h.await_cycle(topics.partition(ns), 2, wait_for, governor="dg-new")
        assert {"lower": got.lower, "upper": got.upper}[side] == ["ped"]
        assert node.stop() == 0
    finally:
        node.stop()
        h.close()


def test_unknown_policy_is_a_usage_error():
    from services.decision.node import main

    with pytest.raises(SystemExit) as exc:
        main(["--policy", "greedy"])
    assert exc.value.code == 2
