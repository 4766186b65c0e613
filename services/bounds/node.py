"""Boundary Generator node: Partition(c) + FrenetObstacles(c) → Corridor(c), via `bounds.corridor` (DESIGN §3).

Scenes are cached by cycle (the last `CACHE` of them); a partition that arrives before its
scene waits, as long as the scene is not older than the cache. Waits for the vehicle params
(first VehicleState) that fix the ego shape and config scale.

Governors (services/decision/node.py has the hand-over protocol): partitions of the active
governor — the highest (epoch, instance) seen — are used, others ignored; each cycle gets at most
one corridor, from one partition, and the corridor carries that partition's governor and epoch.
A scene whose partition is still missing when `LATE` newer scenes have arrived is served from
the last partition of the active governor (held; `partition_cycle` names it) while that governor
has been silent for at most `--governor-timeout`; after that the corridor is closed (every
knot blocked, governor "", the last partition's bounds kept) so the tracker stops the car, and
the Diagnostics notes say so. The next partition of any governor resumes normal corridors.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from common import topics
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    PartitionMsg,
    VehicleStateMsg,
)
from common.model import EgoShape, FrenetScene, Partition
from common.transport import (
    ServiceRuntime,
)
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.bounds.follow import GovernorFollower, Verdict
from services.node_common import CACHE, node_parser, positive, remember, serve, with_overrides
from services.pipeline import PlannerConfig

NAME = "bounds"
LATE = 2  # newer scenes after which a cycle's partition counts as missing
NO_PARTITION = Partition(lower=(), upper=(), risk=(), blocked=(), policy="none")


class BoundsNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object], governor_timeout: float = 1.0):
        self.rt = rt
        self.overrides = overrides
        self.config: BoundsConfig | None = None
        self.ego: EgoShape | None = None
        self.scenes: dict[int, FrenetScene] = {}
        self.pending: dict[int, PartitionMsg] = {}  # partitions whose scene has not arrived yet
        self.served: dict[int, None] = {}  # recent cycles that got their corridor
        self.held: PartitionMsg | None = None  # newest partition of the active governor
        self.follow = GovernorFollower(governor_timeout)
        self.ignored = 0
        self.mode = "waiting"  # waiting (for vehicle params), "" (normal), holding, closed
        self.pub = rt.publisher(topics.corridor(rt.namespace), CorridorMsg)
        rt.subscribe_latest(topics.vehicle_state(rt.namespace), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(rt.namespace), FrenetObstaclesMsg, self.on_scene, maxlen=CACHE)
        # a queue, not the latest: during a hand-over two governors publish on this key
        rt.subscribe_queue(topics.partition(rt.namespace), PartitionMsg, self.on_partition, maxlen=2 * CACHE)
        rt.set_stats(notes=["waiting for vehicle params"])

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.config is not None:  # vehicle params never change within a run
            return
        self.config = with_overrides(PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).bounds, self.overrides)
        self.rt.config = self.config
        self.ego = msg.vehicle.ego_shape()
        self._set_mode("", "")
        for cycle in [c for c in self.pending if c in self.scenes]:
            self._run(self.pending.pop(cycle))

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        cycle = msg.header.cycle
        if self.scenes and cycle + CACHE < max(self.scenes):
            # A restarted bridge numbers its frames from 0 again: the old cycles would mark new ones served.
            self.rt.log.info("cycle ids restarted (%d after %d): forgetting the old cycles", cycle, max(self.scenes))
            self.scenes.clear(), self.pending.clear(), self.served.clear()
            self.held = None
        remember(self.scenes, cycle, msg.to_scene())
        if self.config is None:
            return
        if cycle in self.pending:
            self._run(self.pending.pop(cycle))
        self._serve_overdue()

    def on_partition(self, msg: PartitionMsg) -> None:
        verdict = self.follow.offer(msg.epoch, msg.governor, time.monotonic())
        if verdict is Verdict.IGNORE:
            self.ignored += 1
            self.rt.log.debug("partition of %s epoch %d ignored (following %s)", msg.governor, msg.epoch,
                              self.follow.active)
            return
        if verdict is Verdict.SWITCH:
            self.rt.log.info("following governor %s (epoch %d) from cycle %d", msg.governor, msg.epoch,
                             msg.header.cycle)
        if self.held is None or verdict is Verdict.SWITCH or msg.header.cycle > self.held.header.cycle:
            self.held = msg
        cycle = msg.header.cycle
        if cycle in self.served:
            return
        if self.config is None or cycle not in self.scenes:
            remember(self.pending, cycle, msg)
            return
        self._run(msg)

    def _run(self, msg: PartitionMsg) -> None:
        if not self.follow.follows(msg.epoch, msg.governor):
            return  # waited for its scene while another governor took over
        self._publish(msg.header.cycle, msg)
        self._set_mode("", "")

    def _serve_overdue(self) -> None:
        """Cycles whose partition is missing: the held partition, or a closed corridor once it expired."""
        if self.held is None:
            return  # no governor yet: nothing to hold, and the car has not started
        cycles = list(self.scenes)[:-LATE]
        for cycle in cycles:
            if cycle in self.served or cycle in self.pending or cycle <= self.held.header.cycle:
                continue
            silent = self.follow.silent_for(time.monotonic())
            if self.follow.expired(time.monotonic()):
                self._publish(cycle, None)
                self._set_mode("closed", f"corridor closed: no partition for {silent:.1f} s "
                               f"(> {self.follow.timeout:g} s) from governor {self.held.governor}")
            else:
                self._publish(cycle, self.held)
                self._set_mode("holding", f"holding the partition of governor {self.held.governor} "
                               f"(cycle {self.held.header.cycle}) for {silent:.1f} s")

    def _publish(self, cycle: int, msg: PartitionMsg | None) -> None:
        """Corridor(cycle) from the partition `msg` (held when of another cycle); closed when None: every
        knot blocked, the bounds still those of the last partition so the stopping car keeps clear."""
        scene = self.scenes[cycle]
        basis = self.held if msg is None else msg
        t0 = time.perf_counter()
        corridor = bounds.corridor(scene, NO_PARTITION if basis is None else basis.to_partition(), self.ego,
                                   self.config)
        if msg is None:
            corridor = dataclasses.replace(corridor, blocked=np.ones_like(corridor.blocked))
        self.rt.observe_latency("bg", (time.perf_counter() - t0) * 1e3)
        remember(self.served, cycle, None, size=4 * CACHE)
        if msg is None:
            epoch = 0 if self.follow.active is None else self.follow.active[0]
            out = CorridorMsg.from_corridor(corridor, Header.for_cycle(cycle), governor="", epoch=epoch)
        else:
            held = None if msg.header.cycle == cycle else msg.header.cycle
            out = CorridorMsg.from_corridor(corridor, Header.for_cycle(cycle), governor=msg.governor,
                                            epoch=msg.epoch, partition_cycle=held)
        self.pub.put(out)

    def _set_mode(self, mode: str, note: str) -> None:
        """Diagnostics notes say why the corridor is not the governor's own; logged when the mode changes."""
        if mode != self.mode:
            self.mode = mode
            if note:
                self.rt.log.warning("%s", note)
            elif mode == "" and self.held is not None:
                self.rt.log.info("following governor %s (epoch %d)", self.held.governor, self.held.epoch)
        self.rt.set_stats(notes=[note] if note else [])


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Boundary Generator node", BoundsConfig)
    parser.add_argument("--governor-timeout", type=positive, default=1.0, metavar="S",
                        help="hold the last partition of a silent governor this long, then close the corridor "
                        "[s] (default 1.0)")
    args = parser.parse_args(argv)
    return serve(NAME, parser, args, lambda rt, overrides: BoundsNode(rt, overrides, args.governor_timeout),
                 BoundsConfig)
