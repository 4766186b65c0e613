"""What one Path Optimizer call may spend: a count of the solver's work, and a deadline only where real time rules.

A solve is a pure function of its PathProblem (services/optimizer/problem.py), so a recorded cycle replays to the
same path: its budget is a count of the solver's work (`OptimizerConfig.work_budget`), the same on every machine.
Only where real time rules (the node on the wall clock, the car) is a clock passed in for a deadline on top
(`OptimizerConfig.time_budget`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from services.optimizer.config import OptimizerConfig


class Clock(Protocol):
    """A clock a PO call's deadline is read on [s], passed in only where real time rules (e.g. the node's
    time.thread_time on the wall clock): never read for a result under the sim clock or in process."""

    def __call__(self) -> float: ...


@dataclass
class Budget:
    """What one PO call may spend, all its solves together (the SQP's starts, the re-solve with risk obstacles
    held, the backup's turn): `work` units of the SQP's work — one per QP pass (a banded KKT factorisation) and
    one per trial point of a line search, deterministic — and, with a `clock`, the deadline `seconds` [s] after
    the call began on it. `spent` counts the units used so far."""

    work: int
    clock: Clock | None = None
    seconds: float = math.inf
    spent: int = 0
    began: float = 0.0  # the clock's reading when the call began [s]

    @classmethod
    def for_call(cls, config: OptimizerConfig, clock: Clock | None = None) -> Budget:
        """A call's budget: `config.work_budget`, and with a clock `config.time_budget` on it."""
        if clock is None:
            return cls(config.work_budget)
        return cls(config.work_budget, clock, config.time_budget, began=clock())

    def spend(self, units: int = 1) -> None:
        self.spent += units

    def exhausted(self) -> bool:
        """Every unit spent, or the deadline passed (a clock read only with a clock)."""
        return self.spent >= self.work or (self.clock is not None and self.clock() - self.began >= self.seconds)

    def half_left(self) -> bool:
        """At most half of the work spent, and of the time if a clock reads it."""
        return 2 * self.spent <= self.work and (self.clock is None or 2 * (self.clock() - self.began) <= self.seconds)

    def why(self) -> str:
        """What ran out, for a FALLBACK's message."""
        if self.spent >= self.work:
            return f"work budget ({self.work} units) spent"
        return f"deadline {1e3 * self.seconds:.3g} ms"
