"""The Boundary Generator across cycles: the corridor a cycle gets from the partition it is served
with (its own, one held from an earlier cycle, or none). Pure.

Which partition serves a cycle is the hand-over rule of `services/bounds/follow.py`; this is what
is built from it. The node (services/bounds/node.py), the in-process pipeline (runtime/pipeline.py)
and the replay (tools/replay.py) all call `served_corridor`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from common.model import Corridor, EgoShape, FrenetScene, Partition
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig

NO_PARTITION = Partition(lower=(), upper=(), risk=(), blocked=(), policy="none")
"""No obstacle on either side: the road limits only (a closed corridor's basis when no governor spoke)."""


def served_corridor(scene: FrenetScene, partition: Partition | None, ego: EgoShape, config: BoundsConfig,
                    *, closed: bool = False) -> Corridor:
    """Corridor(c) of `scene` from `partition` (None: `NO_PARTITION`); `closed` (no governor in time)
    blocks every knot, keeping the partition's bounds so the stopping car keeps clear of what it saw."""
    corridor = bounds.corridor(scene, NO_PARTITION if partition is None else partition, ego, config)
    if closed:
        corridor = dataclasses.replace(corridor, blocked=np.ones_like(corridor.blocked))
    return corridor
