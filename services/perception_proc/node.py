"""Data Processor node: ObjectList(c) → FrenetObstacles(c), via `FrameMemory.process`
(`StaticSmoother`, `LateralRates`, `perception.process`) (DESIGN §3).

Waits for the route (ReferencePath, also queried once at start for a late join) and the
vehicle params (first VehicleState: they fix the scale of the stage config).
"""

from __future__ import annotations

import time

import numpy as np

from common import topics
from common.frenet import ReferencePath
from common.messages import (
    FrenetObstaclesMsg,
    Header,
    ObjectListMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.transport import (
    ServiceRuntime,
)
from nodekit.flags import node_parser, with_overrides
from nodekit.inputs import Answering, Waiting, query_route
from nodekit.serving import serve
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.smoothing import FrameMemory

NAME = "perception_proc"


def same_route(a: ReferencePathMsg | None, b: ReferencePathMsg) -> bool:
    return a is not None and np.array_equal(a.waypoints, b.waypoints) and a.road() == b.road()


class PerceptionNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object]):
        self.rt = rt
        self.overrides = overrides
        self.config: PerceptionConfig | None = None
        self.frames: FrameMemory | None = None  # static poses averaged, lateral speeds measured across frames
        self.route: ReferencePathMsg | None = None
        self.ref: ReferencePath | None = None
        self.waiting = Waiting(rt)
        self.pub = Answering(rt.publisher(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg))
        rt.subscribe_latest(topics.reference(rt.namespace), ReferencePathMsg, self.on_route)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_latest(topics.objects(rt.namespace), ObjectListMsg, self.on_objects)
        self._missing()

    def on_route(self, msg: ReferencePathMsg) -> None:
        if not same_route(self.route, msg):
            self.ref = msg.to_reference_path()
            self.route = msg
        self._missing()

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is None:  # vehicle params never change within a run
            self.config = with_overrides(PerceptionConfig.for_vehicle(msg.vehicle.to_vehicle()),
                                         self.overrides)
            self.rt.config = self.config
            self.frames = FrameMemory(self.config)
        self._missing()

    def on_objects(self, msg: ObjectListMsg) -> None:
        if self.pub.again(msg.header.cycle) or self._missing():  # a lockstep resend: what was sent for it
            return
        assert self.frames is not None and self.ref is not None and self.route is not None  # none is missing
        ego = msg.to_ego()
        t0 = time.perf_counter()
        scene = self.frames.process(msg.to_objects(), ego, self.ref, self.route.road())
        self.rt.observe_latency("core", (time.perf_counter() - t0) * 1e3)
        # the frame's own publish time goes down the pipeline: the tracker will not follow a path planned from
        # a frame older than its limit
        header = Header.for_cycle(msg.header.cycle, frame_ns=msg.header.stamp_ns, sim_time=msg.header.sim_time)
        self.pub.put(FrenetObstaclesMsg.from_scene(scene, header, ego))

    def _missing(self) -> list[str]:
        return self.waiting.check(route=self.route, vehicle_params=self.config)


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Data Processor node", PerceptionConfig)
    return serve(NAME, parser, parser.parse_args(argv), PerceptionNode, PerceptionConfig,
                 on_start=lambda rt, node: query_route(rt, node.on_route))
