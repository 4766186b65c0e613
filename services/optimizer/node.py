"""Path Optimizer node: Corridor(c) + FrenetObstacles(c) + Partition(c) → LocalPath(c) (DESIGN §3), once the
route and the vehicle params are in; the corridor's partition, the warm start and the backlog rule are
services/optimizer/cycle.py's."""

from __future__ import annotations

import time

import numpy as np

from common import topics
from common.caches import CACHE, remember
from common.frenet import ReferencePath
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import FrenetScene, Partition
from common.scenario import Vehicle
from common.transport import ServiceRuntime
from nodekit.flags import node_parser, with_overrides
from nodekit.inputs import Answering, Waiting, query_route
from nodekit.serving import serve
from services.bounds.config import BoundsConfig
from services.optimizer.config import OptimizerConfig
from services.optimizer.cycle import Backlog, PartitionKey, SkipLog, WarmStart, source_partition
from services.perception_proc.config import PerceptionConfig

NAME = "optimizer"
BEHIND_LOG_PERIOD = 10.0  # at most one "behind" log line this often [s]: a starved node goes in and out


class OptimizerNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: OptimizerConfig | None = None
        self.bounds: BoundsConfig | None = None
        self.ego: Vehicle | None = None
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self.scenes: dict[int, FrenetScene] = {}
        self.partitions: dict[PartitionKey, Partition] = {}  # the corridor says whose it used
        self.warm: WarmStart | None = None
        self.pending: dict[int, CorridorMsg] = {}  # corridors still missing their scene or partition
        self.waiting = Waiting(rt)
        defaults = with_overrides(OptimizerConfig(), overrides)  # not lengths: the vehicle's scale does not touch them
        self.backlog = Backlog(defaults.backlog_depth, defaults.backlog_smoothing)
        self.skip_log = SkipLog(BEHIND_LOG_PERIOD)
        ns = rt.namespace
        self.pub = Answering(rt.publisher(topics.local_path(ns), LocalPathMsg))
        rt.subscribe_latest(topics.reference(ns), ReferencePathMsg, self.on_route)
        rt.subscribe_latest(topics.vehicle_state(ns), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(ns), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        rt.subscribe_queue(topics.partition(ns), PartitionMsg, self.on_partition, maxlen=2 * CACHE)
        rt.subscribe_queue(topics.corridor(ns), CorridorMsg, self.on_corridor, maxlen=CACHE)  # each, unless behind
        self.waiting.check(route=self.route, vehicle_params=self.config)

    def on_route(self, msg: ReferencePathMsg) -> None:
        if self.route is None or not np.array_equal(self.route.waypoints, msg.waypoints):
            self.ref = msg.to_reference_path()
        self.route = msg
        if self.warm is not None:
            self.warm.on_route(msg.waypoints.tobytes())
        self._drain()

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is None:  # vehicle params never change within a run
            self.ego = msg.vehicle.to_vehicle()
            self.config = with_overrides(OptimizerConfig.for_vehicle(self.ego), self.overrides)
            self.bounds = BoundsConfig.for_vehicle(self.ego)  # for a corridor that does not say its settings
            self.rt.config = self.config
            self.warm = WarmStart(self.config)
            scene = PerceptionConfig.for_vehicle(self.ego)  # the Data Processor's horizon: the problem's size
            self.warm.solver_for(self.ego, scene.horizon, scene.ds)  # built now, not in cycle 1
            if self.route is not None:
                self.warm.on_route(self.route.waypoints.tobytes())
            self._drain()

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        remember(self.scenes, msg.header.cycle, msg.to_scene())
        self._drain()

    def on_partition(self, msg: PartitionMsg) -> None:
        remember(self.partitions, (msg.header.cycle, msg.governor, msg.epoch), msg.to_partition(), size=2 * CACHE)
        self._drain()

    def on_corridor(self, msg: CorridorMsg) -> None:
        if self.pub.again(msg.header.cycle):  # a repeat of the corridor planned last (a lockstep resend)
            return
        key = topics.corridor(self.rt.namespace)
        if self.backlog.skip(self.rt.subscription_stats()[key].parked):  # newer ones waiting behind it
            self.rt.skip(key)  # counted as dropped
            if line := self.skip_log.skipped_one(time.monotonic(), self.backlog.mean_waiting):
                self.rt.log.warning("%s", line)
            return
        remember(self.pending, msg.header.cycle, msg)
        self._drain()

    def _drain(self) -> None:
        """Plan every waiting corridor whose inputs are all here, oldest first."""
        if self.waiting.check(route=self.route, vehicle_params=self.config):
            return
        for cycle in [c for c, m in self.pending.items() if c in self.scenes and self._partition_for(m) is not None]:
            self._plan(self.pending.pop(cycle))

    def _partition_for(self, msg: CorridorMsg) -> Partition | None:
        return source_partition(self.partitions, msg.header.cycle, msg.partition_cycle, msg.governor, msg.epoch,
                                closed=all(msg.blocked))

    def _plan(self, msg: CorridorMsg) -> None:
        assert self.warm is not None and self.ref is not None and self.bounds is not None
        scene = self.scenes[msg.header.cycle]
        t0 = time.perf_counter()
        clock = None if msg.header.lockstep else time.thread_time  # a CPU-time deadline on the wall clock only
        # Algorithm 1 for a held risk side with the settings bounds built this corridor with
        bounds = self.bounds if msg.bounds is None else msg.bounds.to(BoundsConfig)
        partition = self._partition_for(msg)
        assert partition is not None and self.ego is not None  # _drain plans a corridor once both are in
        result = self.warm.plan(scene, partition, msg.to_corridor(), self.ego, self.ref, bounds, clock)
        self.rt.observe_latency("core", (time.perf_counter() - t0) * 1e3)
        out = LocalPathMsg.from_result(result, Header.after(msg.header), stop_s=result.stop_s,
                                       governor=msg.governor, epoch=msg.epoch)
        self.pub.put(out)


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Path Optimizer node", OptimizerConfig)
    return serve(NAME, parser, parser.parse_args(argv), OptimizerNode, OptimizerConfig,
                 on_start=lambda rt, node: query_route(rt, node.on_route))
