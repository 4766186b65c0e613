"""The governor's side of the hand-over protocol, and one governor instance (pure: no Zenoh, no clock).

Governors are ranked by `Rank(epoch, instance)`, compared epoch first, the instance id breaking
ties. Every Partition carries its governor's rank; the bounds stage follows the highest rank it
has seen (see services/bounds/follow.py), so only the ranks decide who governs — no message has
to be delivered for a hand-over to be safe.

A governor starts JOINING: it learns the highest epoch in use (other governors' admin replies,
partitions and corridors it sees), then takes over with that epoch + 1 and becomes ACTIVE. An
ACTIVE governor that sees a partition of a higher rank steps down to STANDBY and stops
publishing; a STANDBY governor takes over again when the governor it yielded to loses its
liveliness token (hot standby).

An ACTIVE governor steps down only once bounds has switched — it sees a corridor of a higher rank
(services/bounds/follow.py switches at a cycle for which it already holds the new governor's
partition) — and still decides the scenes of the cycles before that corridor's, so every cycle
has a partition of its governor: the old one's before the switch, the new one's from it on.

The node (services/decision/node.py) feeds this what it sees:
1. A new governor declares its liveliness token (its announcement), subscribes to partitions and
   corridors, and JOINS: it asks every decision instance for its state (`Peer`) and watches the
   keys for the node's join window; then `joined` tells it to take over with the highest epoch
   seen + 1, or (with `--standby`, when an active governor answered) to stand by.
2. ACTIVE, it publishes a partition for every scene. Bounds switches to it at a cycle for which it
   holds its partition; the old governor keeps publishing until `saw_corridor` sees a corridor of
   the higher rank, then steps down to STANDBY. No cycle falls between the two and none mixes them.
3. The old governor is stopped (`fcp swap --replace` sends it `shutdown`) or stays as a hot
   standby: `lost` makes it take over with a new epoch when the governor it yielded to loses its
   liveliness token. A governor that dies with no standby leaves bounds to hold its last
   partition for a timeout, then close the corridor; the next governor to start resumes the drive.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum

from common.model import Corridor, FrenetScene, Partition, Side
from common.scenario import Vehicle
from services.decision.config import DecisionConfig
from services.decision.core import make_policy
from services.decision.cycle import SideKeeper


class Role(StrEnum):
    JOINING = "joining"  # learning the epoch in use; publishes nothing
    ACTIVE = "active"  # publishes a partition per scene
    STANDBY = "standby"  # yielded to a higher rank; publishes nothing


class Joined(StrEnum):
    """What a joining governor does once its join window is over."""

    TAKE_OVER = "take_over"  # govern with an epoch above every one seen
    STANDBY = "standby"  # an active governor answered and we were asked not to take over
    NOTHING = "nothing"  # no longer joining (it took over meanwhile, e.g. on a lost token)


@dataclass(frozen=True)
class Peer:
    """Another decision instance's state, as its `policy` admin query answers it."""

    instance: str
    epoch: int
    role: str

    @classmethod
    def parse(cls, state: Mapping[str, object]) -> Peer | None:
        """The peer an admin reply describes; None for a reply without a usable instance or epoch."""
        instance, epoch, role = state.get("instance"), state.get("epoch", 0), state.get("role", "")
        if not isinstance(instance, str) or not instance or isinstance(epoch, bool) or not isinstance(epoch, int):
            return None
        return cls(instance, epoch, str(role))

    @staticmethod
    def others(states: Iterable[Mapping[str, object]], instance: str) -> list[Peer]:
        """The peers among admin replies, without `instance` itself and replies that are not a state."""
        peers = (Peer.parse(s) for s in states)
        return [p for p in peers if p is not None and p.instance != instance]


@dataclass(frozen=True, order=True)
class Rank:
    """Who governs: the higher epoch, then the higher instance id (ties of simultaneous joiners)."""

    epoch: int
    governor: str


class Governorship:
    """Role, epoch and the highest other governor seen by one governor instance."""

    def __init__(self, instance: str):
        self.instance = instance
        self.role = Role.JOINING
        self.epoch = 0
        self.max_epoch = 0  # highest epoch seen anywhere (partitions, corridors, admin replies)
        self.leader: Rank | None = None  # highest-ranked other governor seen
        self.until: int | None = None  # stepped down: still decides the cycles before this one
        self.last_cycle = -1  # the newest cycle decided

    @property
    def rank(self) -> Rank:
        return Rank(self.epoch, self.instance)

    @property
    def active(self) -> bool:
        return self.role is Role.ACTIVE

    def saw_epoch(self, epoch: int) -> None:
        """An epoch in use somewhere (a corridor, an admin reply), without a claim to govern."""
        self.max_epoch = max(self.max_epoch, int(epoch))

    def saw_partition(self, epoch: int, governor: str) -> None:
        """A partition of `governor` was published: a rank in use (we step down only when bounds follows it)."""
        if governor == self.instance:
            return
        self.saw_epoch(epoch)
        other = Rank(int(epoch), governor)
        if self.leader is None or other > self.leader:
            self.leader = other

    def saw_corridor(self, epoch: int, governor: str, cycle: int) -> Rank | None:
        """A corridor of `governor` for `cycle`: bounds follows that rank from `cycle` at the latest.
        Returns the rank when we (active, lower) step down to it."""
        self.saw_epoch(epoch)
        if not governor or governor == self.instance:
            return None
        return self._yield(epoch, governor, cycle)

    def saw_take_over(self, epoch: int, governor: str) -> Rank | None:
        """Under the sim clock: `governor` took over at `epoch`. A swap there is made with the clock paused
        between two cycles (remote/swap.py), so no scene is in flight and a higher rank decides every cycle
        after the last one we decided: we step down at once (returns its rank), and bounds, holding only its
        partitions from then on, switches at that cycle in every run alike."""
        if governor == self.instance:
            return None
        self.saw_epoch(epoch)
        return self._yield(epoch, governor, self.last_cycle + 1)

    def _yield(self, epoch: int, governor: str, cycle: int) -> Rank | None:
        self.saw_partition(epoch, governor)
        other = Rank(int(epoch), governor)
        if self.role is Role.ACTIVE and other > self.rank:
            self.role = Role.STANDBY
            self.until = int(cycle)
            return other
        return None

    def publishes(self, cycle: int) -> bool:
        """Whether this governor decides the scene of `cycle` (active, or before bounds switched away)."""
        return self.role is Role.ACTIVE or (self.until is not None and cycle < self.until)

    def take_over(self) -> int:
        """Become ACTIVE with an epoch above every epoch seen; returns it."""
        self.epoch = self.max_epoch + 1
        self.max_epoch = self.epoch
        self.role = Role.ACTIVE
        self.until = None
        return self.epoch

    def stand_by(self) -> None:
        """Join as STANDBY (an active governor exists and we were asked not to take over)."""
        self.role = Role.STANDBY
        self.until = None

    def joined(self, peers: Iterable[Peer], standby: bool) -> Joined:
        """The join window is over: learn the peers' epochs (an ACTIVE one's rank as a leader's), then
        take over, or stand by when `standby` and an active governor answered."""
        peers = list(peers)
        for p in peers:
            self.saw_epoch(p.epoch)
            if p.role == Role.ACTIVE:
                self.saw_partition(p.epoch, p.instance)
        if self.role is not Role.JOINING:
            return Joined.NOTHING
        if standby and any(p.role == Role.ACTIVE for p in peers):
            self.stand_by()
            return Joined.STANDBY
        return Joined.TAKE_OVER

    def notes(self) -> list[str]:
        """The role's Diagnostics notes (none while ACTIVE)."""
        if self.role is Role.JOINING:
            return ["joining: learning the epoch in use"]
        if self.role is Role.STANDBY:
            leader = self.leader
            return ["standby" + ("" if leader is None else f": {leader.governor} governs at epoch {leader.epoch}")]
        return []

    def lost(self, governor: str) -> bool:
        """`governor` lost its liveliness token; True when we (standby) should take over."""
        if self.role is not Role.STANDBY or self.leader is None or self.leader.governor != governor:
            return False
        self.leader = None
        return True


@dataclass(frozen=True)
class Event:
    """An AdminEvent to announce (`topics.events(v, "decision")`), and the line to log for it (empty: none)."""

    event: str
    detail: dict[str, str] = field(default_factory=dict)
    cycle: int = 0
    log: str = ""


class Governor:
    """One decision instance: its policy by name, the per-cycle `SideKeeper` once the vehicle is known, and
    its `Governorship`. The node publishes the partitions it decides and announces the events it returns."""

    def __init__(self, instance: str, policy: str, standby: bool = False):
        self.instance, self.policy_name, self.standby = instance, policy, standby
        self.config: DecisionConfig | None = None  # known with the vehicle params
        self.keeper: SideKeeper | None = None
        self.ship = Governorship(instance)

    def configure(self, config: DecisionConfig, vehicle: Vehicle) -> None:
        """Build the policy and the side keeper (once: the vehicle never changes within a run)."""
        if self.keeper is None:
            self.config = config
            self.keeper = SideKeeper(make_policy(config, self.policy_name), config, vehicle)

    @property
    def shown_config(self) -> DecisionConfig | None:
        """The config as the admin `config` query shows it: with the policy in use."""
        return None if self.config is None else self.config.model_copy(update={"policy": self.policy_name})

    def decide(self, scene: FrenetScene, now: float, cycle: int) -> Partition | None:
        """The partition of `cycle`'s scene at `now` [s], or None when this instance does not decide it."""
        if self.keeper is None or not self.ship.publishes(cycle):
            return None
        self.ship.last_cycle = max(self.ship.last_cycle, int(cycle))
        return self.keeper.partition(scene, now)

    def adopt(self, scene: FrenetScene, corridor: Corridor, now: float, *, closed: bool = False) -> dict[str, Side]:
        """The sides another governor's corridor gives obstacles this one has none for (`SideKeeper.adopt`)."""
        return {} if self.keeper is None else self.keeper.adopt(scene, corridor, now, closed=closed)

    def saw_corridor(self, epoch: int, governor: str, cycle: int) -> Event | None:
        return self._handed_over(self.ship.saw_corridor(epoch, governor, cycle), cycle)

    def saw_take_over(self, epoch: int, governor: str) -> Event | None:
        """Under the sim clock: another governor took over (`Governorship.saw_take_over`)."""
        return self._handed_over(self.ship.saw_take_over(epoch, governor), self.ship.last_cycle + 1)

    def _handed_over(self, successor: Rank | None, cycle: int) -> Event | None:
        if successor is None:
            return None
        return self._event("handed_over", cycle, f"handed over to {successor.governor} (epoch {successor.epoch}): "
                           f"bounds follows it from cycle {cycle} at the latest",
                           successor=successor.governor, successor_epoch=str(successor.epoch))

    def lost(self, instance: str) -> Event | None:
        """`instance` lost its liveliness token: a standby whose leader it was takes over."""
        return self._take_over(f"failover: {instance} lost its liveliness token") if self.ship.lost(instance) else None

    def joined(self, peers: Iterable[Peer]) -> Event | None:
        outcome = self.ship.joined(peers, self.standby)
        if outcome is Joined.STANDBY:
            return self._event("standby", leader="" if self.ship.leader is None else self.ship.leader.governor)
        return self._take_over("joined") if outcome is Joined.TAKE_OVER else None

    def _take_over(self, reason: str) -> Event:
        previous, epoch = self.ship.leader, self.ship.take_over()
        return self._event("take_over", log=f"governing with policy {self.policy_name} at epoch {epoch} ({reason})",
                           epoch=str(epoch), policy=self.policy_name, reason=reason,
                           previous="" if previous is None else previous.governor,
                           previous_epoch="" if previous is None else str(previous.epoch))

    def switch(self, name: str) -> Event:
        """Use a fresh policy `name` from the next cycle, keeping the sides taken; raises UnknownPolicyError
        (and changes nothing) for an unknown name. Before the vehicle params the name is only checked."""
        policy = make_policy(self.config or DecisionConfig(), name)
        old, self.policy_name = self.policy_name, name
        if self.keeper is not None:
            self.keeper.policy = policy
        return self._event("policy", log=f"policy {old} → {name}", old=old, new=name, epoch=str(self.ship.epoch))

    def shutdown(self, target: str, force: bool) -> Event | None:
        """A request that instance `target` stop: the event when it is this one, None for another; raises
        without a target, and for the ACTIVE governor without `force` (a hand-over must not leave none)."""
        if not target:
            raise ValueError("name the instance to stop: shutdown?instance=<id>")
        if target != self.instance:
            return None
        if self.ship.active and not force:
            raise RuntimeError(f"{self.instance} is the active governor: hand over first (or force=true)")
        return self._event("shutdown", role=str(self.ship.role))

    def state(self) -> dict[str, object]:
        """What the `policy` admin query answers (the node adds service and pid)."""
        return {"instance": self.instance, "policy": self.policy_name, "epoch": self.ship.epoch,
                "role": str(self.ship.role)}

    def notes(self) -> list[str]:
        return ([] if self.config is not None else ["waiting for vehicle params"]) + self.ship.notes()

    @property
    def ready(self) -> bool:
        """Configured and governing: a lockstep drive may start (DiagnosticsMsg.ready)."""
        return self.config is not None and self.ship.active

    def _event(self, event: str, cycle: int = 0, log: str = "", **detail: str) -> Event:
        return Event(event, {"policy": self.policy_name, **detail}, cycle, log)
