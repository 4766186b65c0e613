"""Which governor's partition each cycle's corridor is built from (pure: times are passed in).

The bounds side of the hand-over protocol (the governor side is services/decision/handover.py):

- Governors are ranked `(epoch, governor)`. The followed governors form *eras*: the era of a rank
  starts at its switch cycle, and a cycle is governed by the era it falls in. Only the governing
  rank's partition of a cycle is used, so one cycle's corridor never comes from two governors and
  the ranks never go back from one cycle to the next.
- A higher rank takes over at a cycle for which bounds already holds its partition (the cycle of
  that partition when it is not served yet, else the first cycle after the newest served one —
  its next partitions cover it). Until then, and for every cycle before the switch, the previous
  governor's partitions are still used: the old governor keeps publishing until it sees a
  corridor of the new rank (bounds has switched), so no cycle falls between the two.
- A cycle whose governing partition is still missing when `late` newer scenes have arrived is
  served from the newest partition of its governor (held) while the active governor has been
  silent for at most `timeout`; after that, closed. After expiry any governor's partition starts
  a new era (a restarted governor may come back at a lower epoch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Generic, TypeVar

from common.caches import remember

P = TypeVar("P")
Rank = tuple[int, str]  # (epoch, governor instance)
ERAS = 8  # eras kept: more than the overlapping hand-overs that can be in flight


class Verdict(StrEnum):
    FOLLOW = "follow"  # from the active governor
    SWITCH = "switch"  # a new active governor (higher rank, or the first after expiry)
    PREVIOUS = "previous"  # from the governor of an era before the active one, for one of its cycles
    IGNORE = "ignore"  # from a governor that governs none of the cycles it is for


@dataclass(frozen=True)
class Serve(Generic[P]):
    """One cycle's corridor: built from `partition` (of `rank`), closed when `closed`."""

    cycle: int
    rank: Rank | None
    partition: P | None  # None: no partition at all is held (a closed corridor of no governor)
    partition_cycle: int | None = None  # the partition's cycle when it is not `cycle` (held)
    closed: bool = False


@dataclass
class GovernorFollower(Generic[P]):
    timeout: float  # [s] of silence after which the active governor has expired
    late: int = 2  # newer scenes after which a cycle's partition counts as missing
    cache: int = 16  # cycles of scenes and pending partitions kept
    ready: bool = True  # False while bounds cannot build corridors (no vehicle params): nothing is served
    eras: list[tuple[int, Rank]] = field(default_factory=list)  # (first cycle, rank), both increasing
    last_seen: float = field(default=-math.inf)  # [s] arrival of the active governor's newest partition
    scenes: dict[int, None] = field(default_factory=dict)  # cycles whose scene bounds holds
    pending: dict[int, tuple[Rank, P]] = field(default_factory=dict)  # governing partitions awaiting their scene
    served: dict[int, None] = field(default_factory=dict)
    held: dict[Rank, tuple[int, P]] = field(default_factory=dict)  # newest partition of each era's rank

    @property
    def active(self) -> Rank | None:
        return self.eras[-1][1] if self.eras else None

    def governing(self, cycle: int) -> Rank | None:
        """The rank whose partitions build `cycle`'s corridor (the first era's before any era began)."""
        for since, rank in reversed(self.eras):
            if since <= cycle:
                return rank
        return self.eras[0][1] if self.eras else None

    def follows(self, epoch: int, governor: str, cycle: int) -> bool:
        return self.governing(cycle) == (int(epoch), governor)

    def silent_for(self, now: float) -> float:
        """[s] since the active governor's newest partition (inf before any)."""
        return now - self.last_seen

    def expired(self, now: float) -> bool:
        return self.active is not None and self.silent_for(now) > self.timeout

    def offer(self, epoch: int, governor: str, cycle: int, now: float) -> Verdict:
        """A partition of `governor` at `epoch` for `cycle` arrived at time `now` [s]: who governs now."""
        rank = (int(epoch), governor)
        active = self.active
        if rank == active:
            self.last_seen = now
            return Verdict.FOLLOW
        if active is None or self.expired(now):
            self.eras = [(cycle, rank)]
            self.last_seen = now
            return Verdict.SWITCH
        if rank > active:
            since = max([cycle, *(c + 1 for c in self.served)])
            self.eras = [e for e in self.eras if e[0] < since][-(ERAS - 1):] + [(since, rank)]
            self.last_seen = now
            return Verdict.SWITCH
        return Verdict.PREVIOUS if self.follows(epoch, governor, cycle) else Verdict.IGNORE

    def reset(self) -> None:
        """Cycle ids restarted (a restarted bridge numbers from 0): forget cycles, keep the governors."""
        self.scenes.clear()
        self.pending.clear()
        self.served.clear()

    def on_partition(self, epoch: int, governor: str, cycle: int, partition: P, now: float
                     ) -> tuple[Verdict, list[Serve[P]]]:
        verdict = self.offer(epoch, governor, cycle, now)
        if verdict is Verdict.IGNORE:
            return verdict, []
        rank = (int(epoch), governor)
        if rank not in self.held or cycle > self.held[rank][0]:
            self.held[rank] = (cycle, partition)
        ranks = {r for _, r in self.eras}
        for r in [r for r in self.held if r not in ranks]:
            del self.held[r]
        if cycle in self.served or not self.follows(epoch, governor, cycle):
            return verdict, []
        if not self.ready or cycle not in self.scenes:
            remember(self.pending, cycle, (rank, partition), self.cache)
            return verdict, []
        return verdict, [self._serve(Serve(cycle, rank, partition))]

    def on_scene(self, cycle: int, now: float) -> list[Serve[P]]:
        remember(self.scenes, cycle, None, self.cache)
        return self.flush(now)

    def flush(self, now: float) -> list[Serve[P]]:
        """Serve what can be: pending partitions whose scene is here, then overdue cycles (held or closed)."""
        if not self.ready:
            return []
        out = []
        for cycle in [c for c in self.pending if c in self.scenes]:
            rank, partition = self.pending.pop(cycle)
            if cycle not in self.served and self.governing(cycle) == rank:
                out.append(self._serve(Serve(cycle, rank, partition)))
        if not self.eras:
            return out  # no governor yet: nothing to hold, and the car has not started
        first = self.eras[0][0]
        for cycle in list(self.scenes)[:-self.late] if self.late else list(self.scenes):
            if cycle in self.served or cycle in self.pending or cycle < first:
                continue
            active = self.active
            if self.expired(now):
                basis = None if active is None else self.held.get(active)
                out.append(self._serve(Serve(cycle, active, None if basis is None else basis[1],
                                             None if basis is None else basis[0], closed=True)))
                continue
            governing = self.governing(cycle)
            if governing not in self.held:
                governing = active
            if governing is None or governing not in self.held:
                continue  # the active governor's first partition waits for its scene
            held_cycle, partition = self.held[governing]
            out.append(self._serve(Serve(cycle, governing, partition, None if held_cycle == cycle else held_cycle)))
        return out

    def _serve(self, serve: Serve[P]) -> Serve[P]:
        remember(self.served, serve.cycle, None, 4 * self.cache)
        return serve
