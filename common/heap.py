"""The garbage collector kept out of the planning cycle's worst case.

CPython's cyclic collector runs a full (generation-2) collection now and then inside whatever code allocates: every
object the process holds is scanned, the modules, the solvers and the scenario included. Measured in process
(alternating_sides, 30 drives): four full collections of 62–81 ms of CPU, each inside a planning cycle of 5 ms
median — the cycle's worst case. Objects built before the drive live as long as the process, so they are
collected once and then frozen (`gc.freeze`: left out of every later scan); a full collection afterwards scans what
the drive itself allocated. Results never depend on it.
"""

from __future__ import annotations

import gc


def settle() -> None:
    """Collect what is garbage now, then freeze every object that survives (call once the process is set up: a
    service's node built, a drive's planner configured)."""
    gc.collect()
    gc.freeze()
