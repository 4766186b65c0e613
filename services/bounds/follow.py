"""Which governor's partitions the bounds stage follows (pure: times are passed in).

The active governor is the highest `(epoch, governor)` seen; partitions of a lower rank are
ignored, so one cycle's corridor never comes from two governors. When the active governor has
been silent for longer than `timeout` it has expired: the corridor is closed and the next
partition of any governor (a restarted one may start at a lower epoch) is followed again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum


class Verdict(StrEnum):
    FOLLOW = "follow"  # from the active governor
    SWITCH = "switch"  # a new active governor (higher rank, or the first after expiry)
    IGNORE = "ignore"  # from a lower-ranked governor


@dataclass
class GovernorFollower:
    timeout: float  # [s] of silence after which the active governor has expired
    active: tuple[int, str] | None = None  # (epoch, governor)
    last_seen: float = field(default=-math.inf)  # [s] arrival of its newest partition

    def offer(self, epoch: int, governor: str, now: float) -> Verdict:
        """A partition of `governor` at `epoch` arrived at time `now` [s]."""
        rank = (int(epoch), governor)
        if self.active is not None and rank == self.active:
            self.last_seen = now
            return Verdict.FOLLOW
        if self.active is None or rank > self.active or self.expired(now):
            self.active, self.last_seen = rank, now
            return Verdict.SWITCH
        return Verdict.IGNORE

    def follows(self, epoch: int, governor: str) -> bool:
        return self.active == (int(epoch), governor)

    def silent_for(self, now: float) -> float:
        """[s] since the active governor's newest partition (inf before any)."""
        return now - self.last_seen

    def expired(self, now: float) -> bool:
        return self.active is not None and self.silent_for(now) > self.timeout
