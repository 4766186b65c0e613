"""Boundary Generator node: Partition(c) + FrenetObstacles(c) → Corridor(c) (DESIGN §3), once the vehicle
params (first VehicleState) fix the ego; which partition serves a cycle is services/bounds/follow.py's, the
corridor built from it services/bounds/cycle.py's."""

from __future__ import annotations

import time

from common import topics
from common.caches import CACHE, remember
from common.messages import BoundsSettings, CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg, VehicleStateMsg
from common.model import FrenetScene
from common.scenario import Vehicle
from common.transport import ServiceRuntime
from nodekit.flags import node_parser, positive_number, with_overrides
from nodekit.inputs import Answering
from nodekit.serving import serve
from services.bounds.config import BoundsConfig
from services.bounds.cycle import corridor_source, serve_mode, served_corridor
from services.bounds.follow import GovernorFollower, Serve, Verdict

NAME = "bounds"
LATE = 2  # newer scenes after which a cycle's partition counts as missing


class BoundsNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object], governor_timeout: float = 1.0):
        self.rt = rt
        self.overrides = overrides
        self.config: BoundsConfig | None = None
        self.ego: Vehicle | None = None
        self.scenes: dict[int, tuple[FrenetScene, Header]] = {}  # with its header: the corridor's cycle and frame
        self.follow: GovernorFollower[PartitionMsg] = GovernorFollower(governor_timeout, late=LATE, cache=CACHE,
                                                                       ready=False)
        self.mode = "waiting"  # waiting (for vehicle params), "" (normal), holding, closed
        self.pub = Answering(rt.publisher(topics.corridor(rt.namespace), CorridorMsg))
        rt.queryable(topics.corridor(rt.namespace), self.pub.newest)  # a joining governor: the sides being taken
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        # a queue, not the latest: during a hand-over two governors publish on this key
        rt.subscribe_queue(topics.partition(rt.namespace), PartitionMsg, self.on_partition, maxlen=2 * CACHE)
        rt.set_stats(notes=["waiting for vehicle params"])

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is not None:  # vehicle params never change within a run
            return
        self.ego = msg.vehicle.to_vehicle()
        self.config = with_overrides(BoundsConfig.for_vehicle(self.ego), self.overrides)
        self.rt.config = self.config
        self.follow.ready = True
        self._set_mode("", "")
        self._publish_all(self.follow.flush(self.now(msg.header)))

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        cycle = msg.header.cycle
        if self.pub.again(cycle):  # a repeat of the scene served last (a lockstep resend)
            return
        if self.scenes and cycle + CACHE < max(self.scenes):
            # A restarted bridge numbers its frames from 0 again: the old cycles would mark new ones served.
            self.rt.log.info("cycle ids restarted (%d after %d): forgetting the old cycles", cycle, max(self.scenes))
            self.scenes.clear()
            self.follow.reset()
        remember(self.scenes, cycle, (msg.to_scene(), msg.header))
        self._publish_all(self.follow.on_scene(cycle, self.now(msg.header)))

    def on_partition(self, msg: PartitionMsg) -> None:
        verdict, serves = self.follow.on_partition(msg.epoch, msg.governor, msg.header.cycle, msg,
                                                   self.now(msg.header))
        if verdict is Verdict.IGNORE:
            self.rt.log.debug("partition of %s epoch %d ignored (following %s)", msg.governor, msg.epoch,
                              self.follow.active)
        elif verdict is Verdict.SWITCH:
            self.rt.log.info("following governor %s (epoch %d) from cycle %d", msg.governor, msg.epoch,
                             self.follow.eras[-1][0])
        self._publish_all(serves)

    @staticmethod
    def now(header: Header) -> float:
        """The governor timeout's clock [s]: the simulated time under the sim clock, else this host's."""
        return header.sim_time if header.sim_time is not None else time.monotonic()

    def _publish_all(self, serves: list[Serve[PartitionMsg]]) -> None:
        for one in serves:
            header = self._publish(one)
            self._set_mode(*serve_mode(one, self.follow.silent_for(self.now(header)), self.follow.timeout))

    def _publish(self, serve: Serve[PartitionMsg]) -> Header:
        """Corridor(cycle) from the serve's partition (held when of another cycle; closed: `served_corridor`)."""
        scene, scene_header = self.scenes[serve.cycle]
        assert self.ego is not None and self.config is not None  # served once the vehicle params came (ready)
        basis = serve.partition
        t0 = time.perf_counter()
        corridor = served_corridor(scene, None if basis is None else basis.to_partition(), self.ego, self.config,
                                   closed=serve.closed)
        self.rt.observe_latency("core", (time.perf_counter() - t0) * 1e3)
        header = Header.after(scene_header)
        src = corridor_source(serve)
        self.pub.put(CorridorMsg.from_corridor(corridor, header, governor=src.governor, epoch=src.epoch,
                                               partition_cycle=src.partition_cycle, bounds=BoundsSettings.of(self.config)))
        return header

    def _set_mode(self, mode: str, note: str) -> None:
        """Diagnostics notes say why the corridor is not the governor's own; logged when the mode changes."""
        if mode != self.mode:
            self.mode = mode
            if note:
                self.rt.log.warning("%s", note)
            elif mode == "" and self.follow.active is not None:
                self.rt.log.info("following governor %s (epoch %d)", self.follow.active[1], self.follow.active[0])
        self.rt.set_stats(notes=[note] if note else [], ready=self.follow.ready)


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Boundary Generator node", BoundsConfig)
    parser.add_argument("--governor-timeout", type=positive_number, default=1.0, metavar="S",
                        help="hold the last partition of a silent governor this long, then close the corridor "
                        "[s] (default 1.0)")
    args = parser.parse_args(argv)
    return serve(NAME, parser, args, lambda rt, overrides: BoundsNode(rt, overrides, args.governor_timeout),
                 BoundsConfig)
