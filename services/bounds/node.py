"""Boundary Generator node: Partition(c) + FrenetObstacles(c) → Corridor(c), via `bounds.corridor` (DESIGN §3).

Scenes are cached by cycle (the last `CACHE` of them); a partition that arrives before its
scene waits, as long as the scene is not older than the cache. Waits for the vehicle params
(first VehicleState) that fix the ego shape and config scale.
"""

from __future__ import annotations

import time

from common import topics
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    PartitionMsg,
    VehicleStateMsg,
)
from common.model import EgoShape, FrenetScene
from common.transport import (
    ServiceRuntime,
)
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.node_common import CACHE, node_parser, remember, serve, with_overrides
from services.pipeline import PlannerConfig

NAME = "bounds"


class BoundsNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: BoundsConfig | None = None
        self.ego: EgoShape | None = None
        self.scenes: dict[int, FrenetScene] = {}
        self.pending: dict[int, PartitionMsg] = {}  # partitions whose scene has not arrived yet
        self.pub = rt.publisher(topics.corridor(rt.namespace), CorridorMsg)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        rt.subscribe_latest(topics.partition(rt.namespace), PartitionMsg, self.on_partition)
        rt.set_stats(notes=["waiting for vehicle params"])

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is not None:  # vehicle params never change within a run
            return
        self.config = with_overrides(PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).bounds, self.overrides)
        self.rt.config = self.config
        self.ego = msg.vehicle.ego_shape()
        self.rt.set_stats(notes=[])
        for cycle in [c for c in self.pending if c in self.scenes]:
            self._run(self.pending.pop(cycle))

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        cycle = msg.header.cycle
        remember(self.scenes, cycle, msg.to_scene())
        if cycle in self.pending and self.config is not None:
            self._run(self.pending.pop(cycle))

    def on_partition(self, msg: PartitionMsg) -> None:
        if self.config is None or msg.header.cycle not in self.scenes:
            remember(self.pending, msg.header.cycle, msg)
            return
        self._run(msg)

    def _run(self, msg: PartitionMsg) -> None:
        scene = self.scenes[msg.header.cycle]
        t0 = time.perf_counter()
        corridor = bounds.corridor(scene, msg.to_partition(), self.ego, self.config)
        self.rt.observe_latency("bg", (time.perf_counter() - t0) * 1e3)
        header = Header.for_cycle(msg.header.cycle)
        self.pub.put(CorridorMsg.from_corridor(corridor, header, governor=msg.governor, epoch=msg.epoch))


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Boundary Generator node", BoundsConfig)
    return serve(NAME, parser, parser.parse_args(argv), BoundsNode, BoundsConfig)
