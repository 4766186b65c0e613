"""What a PO call may spend (services/optimizer/budget.py): a count of work units, a deadline only on a clock
passed in, and which of them ran out."""

from __future__ import annotations

import pytest

from services.optimizer.budget import Budget
from services.optimizer.config import OptimizerConfig


class Ticking:
    """A clock that reads `start` and then advances `step` seconds per reading [s]."""

    def __init__(self, start: float = 100.0, step: float = 0.0):
        self.now, self.step, self.readings = start, step, 0

    def __call__(self) -> float:
        self.readings += 1
        value = self.now
        self.now += self.step
        return value


def test_a_call_without_a_clock_counts_work_only():
    budget = Budget.for_call(OptimizerConfig(work_budget=3))
    assert budget.work == 3 and budget.clock is None and budget.seconds == float("inf")
    assert not budget.exhausted() and budget.half_left()
    budget.spend(2)
    assert not budget.exhausted() and not budget.half_left()  # 2 of 3 spent: more than half
    budget.spend()
    assert budget.exhausted() and budget.why() == "work budget (3 units) spent"


def test_half_of_the_work_still_leaves_half():
    budget = Budget(work=10, spent=5)
    assert budget.half_left()
    budget.spend()
    assert not budget.half_left()


def test_a_clock_adds_the_time_budget_from_the_call_s_start():
    clock = Ticking(start=100.0)
    budget = Budget.for_call(OptimizerConfig(work_budget=10**6, time_budget=0.02), clock)
    assert budget.began == 100.0 and budget.seconds == 0.02 and clock.readings == 1
    clock.now = 100.009
    assert not budget.exhausted() and budget.half_left()
    clock.now = 100.011  # more than half of the 20 ms
    assert not budget.exhausted() and not budget.half_left()
    clock.now = 100.021
    assert budget.exhausted() and budget.why() == "deadline 20 ms"


def test_work_spent_is_reported_before_a_passed_deadline():
    budget = Budget(work=1, clock=Ticking(start=5.0), seconds=1.0, spent=1, began=0.0)
    assert budget.exhausted() and budget.why() == "work budget (1 units) spent"


@pytest.mark.parametrize("spent", [0, 7])
def test_spent_work_never_reads_the_clock(spent):
    def no_clock() -> float:
        raise AssertionError("the clock was read")

    budget = Budget(work=7, spent=spent)
    assert budget.exhausted() is (spent == 7)
    assert budget.half_left() is (spent == 0)
    with_clock = Budget(work=7, clock=no_clock, seconds=1.0, spent=7)
    assert with_clock.exhausted()  # the work decides first: no reading
