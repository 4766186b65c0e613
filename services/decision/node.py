"""Decision Governor node: FrenetObstacles(c) → Partition(c), via `SideKeeper.partition` (DESIGN §3).

`--policy` picks the policy (default: the config's); the governor (services/decision/cycle.py)
keeps the sides taken across cycles, the scene's header stamp as its clock. Waits for the
vehicle params (first VehicleState) that fix the ego shape and config scale.

Admin (DESIGN §3, `fcp swap decision`):
- `admin(v, "decision", "policy")`: without a `policy` parameter (or payload), the governor's
  state {instance, policy, epoch, role, pid}; with `policy=NAME`, switches to a fresh policy of
  that name from the next cycle and replies {old, new, ...}; an unknown name is an error reply
  and nothing changes. Every instance answers (a standby switches too).
- `admin(v, "decision", "shutdown")` with `instance=ID`: that instance stops (exit 0); an
  ACTIVE governor refuses unless `force=true`, so a hand-over cannot leave the car without one.
Every change is an AdminEvent on `topics.events(v, "decision")`: take_over, handed_over,
policy, shutdown.

Hand-over (ranks and roles in services/decision/handover.py). Every Partition carries the
governor's instance id and epoch; bounds follows the highest (epoch, instance) and ignores the
rest, so one cycle's corridor never comes from two governors:
1. A new governor declares its liveliness token (its announcement), subscribes to partitions and
   corridors, and JOINS: it asks every decision instance for its state and watches the keys for
   `JOIN_WINDOW`; the highest epoch it saw + 1 is its epoch.
2. It takes over (ACTIVE) and publishes a partition for every scene from then on. Bounds switches
   to it at a cycle for which it holds its partition and keeps using the old governor's
   partitions for the cycles before (services/bounds/follow.py). The old governor keeps
   publishing until it sees a corridor of the higher rank — bounds has switched — then steps
   down to STANDBY, still deciding the scenes of the cycles before that corridor's. No cycle
   falls between the two and none mixes them.
3. The old governor is stopped (`fcp swap --replace` sends it `shutdown`) or stays as a hot
   standby: when the governor it yielded to loses its liveliness token, it takes over with a
   new epoch. With `--standby` a new governor joins as standby if an active one answers.
A governor that dies with no standby leaves bounds to hold its last partition for a timeout,
then close the corridor (services/bounds/node.py); the next governor to start resumes the drive.
"""

from __future__ import annotations

import json
import threading
import time
from typing import get_args

import zenoh

from common import topics
from common.messages import AdminEventMsg, CorridorMsg, FrenetObstaclesMsg, Header, PartitionMsg, VehicleStateMsg
from common.model import EgoShape
from common.transport import AdminRequest, ServiceRuntime, query_admin
from runtime.config import PlannerConfig
from runtime.node_common import node_parser, serve, with_overrides
from services.decision import core as decision
from services.decision.config import DecisionConfig
from services.decision.cycle import SideKeeper
from services.decision.handover import Governorship, Role

NAME = "decision"
POLICIES = get_args(DecisionConfig.model_fields["policy"].annotation)
JOIN_WINDOW = 0.3  # [s] a new governor watches partitions and corridors before taking over (≥ a few cycles)


class DecisionNode:
    def __init__(self, rt: ServiceRuntime, overrides: dict[str, object], policy: str | None, standby: bool):
        self.rt = rt
        self.overrides = overrides
        self.policy_name = policy or str(overrides.get("policy", DecisionConfig().policy))
        self.policy: decision.DecisionPolicy | None = None
        self.governor: SideKeeper | None = None  # the per-cycle memory and switch rule around the policy
        self.config: DecisionConfig | None = None
        self.ego: EgoShape | None = None
        self.standby = standby
        self.gov = Governorship(rt.instance)
        ns = rt.namespace
        self.pub = rt.publisher(topics.partition(ns), PartitionMsg)
        self.events = rt.publisher(topics.events(ns, NAME), AdminEventMsg)
        rt.subscribe_latest(topics.vehicle_state(ns), VehicleStateMsg, self.on_state)
        rt.subscribe_queue(topics.frenet_obstacles(ns), FrenetObstaclesMsg, self.on_scene, maxlen=4)
        rt.subscribe_queue(topics.partition(ns), PartitionMsg, self.on_partition, maxlen=64)
        # the latest is enough: bounds never goes back to a lower rank, so any corridor of the new rank makes this
        # governor step down (a later one only makes it decide a few more cycles, which bounds ignores)
        rt.subscribe_latest(topics.corridor(ns), CorridorMsg, self.on_corridor)
        rt.add_admin("policy", self.on_policy_query)
        rt.add_admin("shutdown", self.on_shutdown_query)
        self._notes()

    # -- inputs ------------------------------------------------------------------------
    def on_state(self, msg: VehicleStateMsg) -> None:
        if self.policy is not None:  # vehicle params never change within a run
            return
        self.config = with_overrides(PlannerConfig.for_vehicle(msg.vehicle.to_vehicle()).decision, self.overrides)
        self.policy = decision.make_policy(self.config, self.policy_name)
        self.governor = SideKeeper(self.policy, self.config, msg.vehicle.ego_shape())
        self.rt.config = self.config.model_copy(update={"policy": self.policy_name})
        self.ego = msg.vehicle.ego_shape()
        self._notes()

    def on_scene(self, msg: FrenetObstaclesMsg) -> None:
        if self.policy is None or not self.gov.publishes(msg.header.cycle):
            return
        t0 = time.perf_counter()
        partition = self.governor.partition(msg.to_scene(), msg.header.stamp_ns * 1e-9)
        self.rt.observe_latency("dg", (time.perf_counter() - t0) * 1e3)
        header = Header.for_cycle(msg.header.cycle)
        self.pub.put(PartitionMsg.from_partition(partition, header, governor=self.rt.instance, epoch=self.gov.epoch))

    def on_partition(self, msg: PartitionMsg) -> None:
        self.gov.saw_partition(msg.epoch, msg.governor)

    def on_corridor(self, msg: CorridorMsg) -> None:
        successor = self.gov.saw_corridor(msg.epoch, msg.governor, msg.header.cycle)
        if successor is not None:
            self.rt.log.info("handed over to %s (epoch %d): bounds follows it from cycle %d at the latest",
                             successor.governor, successor.epoch, msg.header.cycle)
            self._event("handed_over", cycle=msg.header.cycle, successor=successor.governor,
                        successor_epoch=str(successor.epoch))
            self._notes()

    def on_token_lost(self, instance: str) -> None:
        if self.gov.lost(instance):
            self._take_over(reason=f"failover: {instance} lost its liveliness token")

    # -- hand-over ---------------------------------------------------------------------
    def join(self) -> None:
        """Off the worker: learn the epochs in use, then take over (or stand by) on the worker."""
        t0 = time.monotonic()
        others: list[dict] = []
        try:
            replies = query_admin(self.rt.session, topics.admin(self.rt.namespace, NAME, "policy"), timeout=1.0)
            for reply in replies:
                if reply.ok is not None:
                    state = decode_json(reply.ok.payload.to_bytes())
                    if state.get("instance") != self.rt.instance:
                        others.append(state)
        except Exception as err:  # noqa: BLE001 — a closing session: nothing to join
            self.rt.log.debug("join query: %s", err)
        time.sleep(max(0.0, JOIN_WINDOW - (time.monotonic() - t0)))
        self.rt.call_soon(lambda: self._joined(others))

    def _joined(self, others: list[dict]) -> None:
        for state in others:
            self.gov.saw_epoch(int(state.get("epoch", 0)))
            if state.get("role") == Role.ACTIVE:
                self.gov.saw_partition(int(state.get("epoch", 0)), str(state.get("instance")))
        if self.gov.role is not Role.JOINING:
            return
        if self.standby and any(s.get("role") == Role.ACTIVE for s in others):
            self.gov.stand_by()
            self._event("standby", leader="" if self.gov.leader is None else self.gov.leader.governor)
            self._notes()
            return
        self._take_over(reason="joined")

    def _take_over(self, reason: str) -> None:
        previous = self.gov.leader
        epoch = self.gov.take_over()
        self.rt.log.info("governing with policy %s at epoch %d (%s)", self.policy_name, epoch, reason)
        self._event("take_over", epoch=str(epoch), policy=self.policy_name, reason=reason,
                    previous="" if previous is None else previous.governor,
                    previous_epoch="" if previous is None else str(previous.epoch))
        self._notes()

    # -- admin -------------------------------------------------------------------------
    def state(self) -> dict[str, object]:
        return {"service": NAME, "instance": self.rt.instance, "pid": self.rt.pid, "policy": self.policy_name,
                "epoch": self.gov.epoch, "role": str(self.gov.role)}

    def on_policy_query(self, req: AdminRequest) -> dict[str, object]:
        name = req.parameters.get("policy") or (req.payload.decode().strip() if req.payload else "")
        if not name:
            return self.state()
        if self.config is not None:
            policy = decision.make_policy(self.config, name)  # UnknownPolicyError → error reply, nothing changes
        else:
            decision.make_policy(DecisionConfig(), name)  # validate; built when the vehicle params arrive
            policy = None
        old, self.policy_name = self.policy_name, name
        if policy is not None:
            self.policy = self.governor.policy = policy  # the sides already taken stay
            self.rt.config = self.config.model_copy(update={"policy": name})
        self.rt.log.info("policy %s → %s", old, name)
        self._event("policy", old=old, new=name, epoch=str(self.gov.epoch))
        return {**self.state(), "old": old, "new": name}

    def on_shutdown_query(self, req: AdminRequest) -> dict[str, object]:
        target = req.parameters.get("instance")
        if not target:
            raise ValueError("name the instance to stop: shutdown?instance=<id>")
        if target != self.rt.instance:
            return {**self.state(), "stopping": False}
        if self.gov.active and req.parameters.get("force", "").lower() not in ("1", "true", "yes"):
            raise RuntimeError(f"{self.rt.instance} is the active governor: hand over first (or force=true)")
        self._event("shutdown", role=str(self.gov.role))
        self.rt.call_soon(self.rt.request_stop)  # after this reply is sent
        return {**self.state(), "stopping": True}

    def _event(self, event: str, cycle: int = 0, **detail: str) -> None:
        self.events.put(AdminEventMsg(header=Header.for_cycle(cycle), service=NAME, instance=self.rt.instance,
                                      event=event, detail={"policy": self.policy_name, **detail}))

    def _notes(self) -> None:
        notes = [] if self.config is not None else ["waiting for vehicle params"]
        if self.gov.role is Role.JOINING:
            notes.append("joining: learning the epoch in use")
        elif self.gov.role is Role.STANDBY:
            leader = self.gov.leader
            notes.append("standby" + ("" if leader is None else f": {leader.governor} governs at epoch {leader.epoch}"))
        self.rt.set_stats(notes=notes)


def decode_json(payload: bytes) -> dict:
    try:
        value = json.loads(payload)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def start(rt: ServiceRuntime, node: DecisionNode):
    """After the liveliness token is declared: watch the other governors' tokens, then join."""

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            try:
                alive = topics.parse_alive(str(sample.key_expr))
            except ValueError:
                return
            if alive.service == NAME:
                rt.call_soon(lambda: node.on_token_lost(alive.instance))

    sub = rt.session.liveliness().declare_subscriber(topics.alive_all(rt.namespace), on_token)
    threading.Thread(target=node.join, name=f"{NAME}-join", daemon=True).start()
    return sub.undeclare


def main(argv: list[str] | None = None) -> int:
    parser = node_parser(NAME, "FCP Decision Governor node", DecisionConfig)
    parser.add_argument("--policy", choices=POLICIES, default=None,
                        help="decision policy (default: the config's policy, cost)")
    parser.add_argument("--standby", action="store_true",
                        help="join as hot standby when an active governor answers (default: take over)")
    args = parser.parse_args(argv)
    return serve(NAME, parser, args, lambda rt, overrides: DecisionNode(rt, overrides, args.policy, args.standby),
                 DecisionConfig, on_start=start)
