"""Decision Governor node: FrenetObstacles(c) → Partition(c), via the governor's `SideKeeper` (DESIGN §3).

Who governs (join, take over, step down, fail over) is services/decision/handover.py's; the admin queries
(`fcp swap decision`) are services/decision/admin.py's.
"""

from __future__ import annotations

import time

from common import topics
from common.messages import AdminEventMsg, CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg, VehicleStateMsg
from common.model import POLICY_NAMES
from common.transport import ServiceRuntime
from nodekit.flags import node_parser, with_overrides
from nodekit.inputs import Answering
from nodekit.serving import serve
from services.decision import admin
from services.decision.config import DecisionConfig
from services.decision.handover import Event, Governor

NAME = "decision"


class DecisionNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object], policy: str | None, standby: bool):
        self.rt, self.overrides = rt, overrides
        self.gov = Governor(rt.instance, policy or str(overrides.get("policy", DecisionConfig().policy)), standby)
        ns = rt.namespace
        self.pub = Answering(rt.publisher(topics.partition(ns), PartitionMsg))
        self.events = rt.publisher(topics.events(ns, NAME), AdminEventMsg)
        rt.subscribe_latest(topics.vehicle_state(ns), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(ns), FrenetObstaclesMsg, self.on_scene, maxlen=4)
        rt.subscribe_queue(topics.partition(ns), PartitionMsg, lambda m: self.gov.ship.saw_partition(m.epoch, m.governor),
                           maxlen=64)
        # the latest is enough: bounds never goes back to a lower rank, so any corridor of the new rank makes this
        # governor step down (a later one only makes it decide a few more cycles, which bounds ignores)
        self.foreign: CorridorMsg | None = None  # the last corridor of another governor, not yet adopted from
        self.published = 0  # partitions this instance published
        rt.subscribe_latest(topics.corridor(ns), CorridorMsg, self.on_corridor)
        rt.subscribe_queue(topics.events(ns, NAME), AdminEventMsg, self.on_event, maxlen=64)
        self.lockstep = False  # the scenes come under the sim clock
        admin.add_queries(rt, self.gov, self.announce, NAME)
        self.stats()

    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.gov.config is None:  # vehicle params never change within a run
            vehicle = msg.vehicle.to_vehicle()
            self.gov.configure(with_overrides(DecisionConfig.for_vehicle(vehicle), self.overrides), vehicle)
            self.rt.config = self.gov.shown_config
            self.stats()

    def on_corridor(self, msg: CorridorMsg) -> None:
        if msg.governor and msg.governor != self.rt.instance:
            self.foreign = msg
        elif not msg.governor and not self.published and all(msg.blocked):
            # bounds closed the corridor, no governor having spoken in time (the old one died longer ago than
            # bounds' governor timeout): its bounds are still those of the partition it held last
            self.foreign = msg
        self.announce(self.gov.saw_corridor(msg.epoch, msg.governor, msg.header.cycle))

    def on_event(self, msg: AdminEventMsg) -> None:
        if msg.event == "take_over" and self.lockstep and msg.detail.get("epoch", "").isdigit():
            self.announce(self.gov.saw_take_over(int(msg.detail["epoch"]), msg.instance))

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        if self.pub.again(msg.header.cycle):  # a repeat of the scene decided last (a lockstep resend)
            return
        t0 = time.perf_counter()
        scene, now, self.lockstep = msg.to_scene(), msg.header.time(), msg.header.lockstep
        if self.foreign is not None:  # hold the sides the car is taking under another governor (SideKeeper.adopt)
            closed = not self.foreign.governor
            taken = self.gov.adopt(scene, self.foreign.to_corridor(), now, closed=closed)
            if taken:
                whose = "the corridor bounds closed" if closed else f"{self.foreign.governor}'s corridor"
                self.rt.log.warning("holding the sides of %s: %s", whose,
                                    ", ".join(f"{oid} {side}" for oid, side in taken.items()))
            self.foreign = None
        partition = self.gov.decide(scene, now, msg.header.cycle)
        if partition is not None:
            self.rt.observe_latency("core", (time.perf_counter() - t0) * 1e3)
            self.pub.put(PartitionMsg.from_partition(partition, Header.after(msg.header), governor=self.rt.instance,
                                                     epoch=self.gov.ship.epoch))
            self.published += 1

    def announce(self, event: Event | None) -> None:
        """Log, publish the AdminEvent and refresh the notes."""
        if event is None:
            return
        if event.log:
            self.rt.log.info("%s", event.log)
        self.events.put(AdminEventMsg(header=Header.for_cycle(event.cycle), service=NAME, instance=self.rt.instance,
                                      event=event.event, detail=event.detail))
        self.stats()

    def stats(self) -> None:
        self.rt.set_stats(notes=self.gov.notes(), ready=self.gov.ready)


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Decision Governor node", DecisionConfig)
    parser.add_argument("--policy", choices=POLICY_NAMES, default=None,
                        help="decision policy (default: the config's policy, cost)")
    parser.add_argument("--standby", action="store_true",
                        help="join as hot standby when an active governor answers (default: take over)")
    args = parser.parse_args(argv)
    return serve(NAME, parser, args, lambda rt, overrides: DecisionNode(rt, overrides, args.policy, args.standby),
                 DecisionConfig, on_start=lambda rt, node: admin.join(rt, node.gov, node.announce, node.on_corridor, NAME))
