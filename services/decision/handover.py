"""The governor's side of the hand-over protocol (pure: no Zenoh, no clock).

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
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Role(StrEnum):
    JOINING = "joining"  # learning the epoch in use; publishes nothing
    ACTIVE = "active"  # publishes a partition per scene
    STANDBY = "standby"  # yielded to a higher rank; publishes nothing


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

    def lost(self, governor: str) -> bool:
        """`governor` lost its liveliness token; True when we (standby) should take over."""
        if self.role is not Role.STANDBY or self.leader is None or self.leader.governor != governor:
            return False
        self.leader = None
        return True
