"""The Boundary Generator across cycles: the corridor a cycle gets from the partition it is served
with (its own, one held from an earlier cycle, or none). Pure.

Which partition serves a cycle is the hand-over rule of `services/bounds/follow.py`; this is what
is built from it. The node (services/bounds/node.py), the in-process pipeline (composition/pipeline.py)
and the replay (tools/replay.py) all call `served_corridor`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np

from common.model import Corridor, FrenetScene, Partition
from common.scenario import Vehicle
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.bounds.follow import Serve

P = TypeVar("P")  # what a serve's partition is: a Partition in process, a PartitionMsg in the node

NO_PARTITION = Partition(lower=(), upper=(), risk=(), blocked=(), policy="none")
"""No obstacle on either side: the road limits only (a closed corridor's basis when no governor spoke)."""


class Ranked(Protocol):
    """What a served partition says of whose it is (a PartitionMsg's governor and epoch)."""

    @property
    def governor(self) -> str: ...

    @property
    def epoch(self) -> int: ...


R = TypeVar("R", bound=Ranked)


@dataclass(frozen=True)
class CorridorSource:
    """Whose partition a corridor says it follows: the governor ('' for a closed corridor), its epoch, and the
    partition's cycle when it was held from an earlier one (None: its own cycle, or none)."""

    governor: str
    epoch: int
    partition_cycle: int | None = None


def corridor_source(serve: Serve[R]) -> CorridorSource:
    """The source a served cycle's corridor names: a closed one (or one of no partition) no governor's, at the epoch
    of the rank it was closed under (0 when none spoke)."""
    if serve.closed or serve.partition is None:
        return CorridorSource("", 0 if serve.rank is None else serve.rank[0])
    return CorridorSource(serve.partition.governor, serve.partition.epoch, serve.partition_cycle)


def served_corridor(scene: FrenetScene, partition: Partition | None, ego: Vehicle, config: BoundsConfig,
                    *, closed: bool = False) -> Corridor:
    """Corridor(c) of `scene` from `partition` (None: `NO_PARTITION`); `closed` (no governor in time)
    blocks every knot, keeping the partition's bounds so the stopping car keeps clear of what it saw."""
    corridor = bounds.corridor(scene, NO_PARTITION if partition is None else partition, ego, config)
    if closed:
        corridor = dataclasses.replace(corridor, blocked=np.ones_like(corridor.blocked))
    return corridor


def serve_mode(serve: Serve[P], silent_for: float, timeout: float) -> tuple[str, str]:
    """(mode, note) of a served cycle for the Diagnostics: "" (the governor's own partition), "holding"
    (one held from an earlier cycle) or "closed"; `silent_for` [s]: since the governor last spoke."""
    if serve.closed:
        held = "none" if serve.rank is None else serve.rank[1]
        return "closed", f"corridor closed: no partition for {silent_for:.1f} s (> {timeout:g} s) from governor {held}"
    if serve.partition_cycle is not None and serve.rank is not None:
        return "holding", (f"holding the partition of governor {serve.rank[1]} (cycle {serve.partition_cycle}) "
                           f"for {silent_for:.1f} s")
    return "", ""
