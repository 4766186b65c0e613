"""Decision Governor node: FrenetObstacles(c) → Partition(c), via the policy's `partition` (DESIGN §3).

`--policy` picks the policy (default: the config's); it keeps its memory (hysteresis) across
cycles. Waits for the vehicle params (first VehicleState) that fix the ego shape and config scale.
"""

from __future__ import annotations

import time
from typing import get_args

from common import topics
from common.messages import FrenetObstaclesMsg, Header, PartitionMsg, VehicleStateMsg
from common.model import EgoShape
from common.transport import (
    ServiceRuntime,
)
from services.decision import core as decision
from services.decision.config import DecisionConfig
from services.node_common import node_parser, serve, with_overrides
from services.pipeline import PlannerConfig

NAME = "decision"
EPOCH = 1  # governor hand-over (live swap) is not implemented yet: one epoch per run
POLICIES = get_args(DecisionConfig.model_fields["policy"].annotation)


class DecisionNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object], policy: str | None):
        self.rt = rt
        self.overrides = overrides
        self.policy_name = policy
        self.policy: decision.DecisionPolicy | None = None
        self.ego: EgoShape | None = None
        self.pub = rt.publisher(topics.partition(rt.namespace), PartitionMsg)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_latest(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg, self.on_scene)
        rt.set_stats(notes=["waiting for vehicle params"])

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.policy is not None:  # vehicle params never change within a run
            return
        config = with_overrides(PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).decision, self.overrides)
        self.policy = decision.make_policy(config, self.policy_name)
        self.rt.config = config.model_copy(update={"policy": self.policy_name or config.policy})
        self.ego = msg.vehicle.ego_shape()
        self.rt.set_stats(notes=[])

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        if self.policy is None:
            self.rt.log.debug("cycle %d skipped: no vehicle params yet", msg.header.cycle)
            return
        scene = msg.to_scene()
        t0 = time.perf_counter()
        partition = self.policy.partition(scene, self.ego)
        self.rt.observe_latency("dg", (time.perf_counter() - t0) * 1e3)
        header = Header.for_cycle(msg.header.cycle)
        self.pub.put(PartitionMsg.from_partition(partition, header, governor=self.rt.instance, epoch=EPOCH))


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Decision Governor node", DecisionConfig)
    parser.add_argument("--policy", choices=POLICIES, default=None,
                        help="decision policy (default: the config's policy, cost)")
    args = parser.parse_args(argv)
    return serve(NAME, parser, args, lambda rt, overrides: DecisionNode(rt, overrides, args.policy), DecisionConfig)
