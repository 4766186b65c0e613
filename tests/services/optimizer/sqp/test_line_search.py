"""The SQP's line search (services/optimizer/sqp/line_search.py): a good step is taken whole, an overshoot is
halved until the ℓ1 merit decreases, every trial point is a unit of the budget, and the curvature penalty's slope
is its derivative."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.model import EgoFrenet
from services.optimizer.budget import Budget
from services.optimizer.sqp.line_search import MAX_TRIAL_POINTS, line_search, penalty_slope
from services.optimizer.sqp.qp import BandedQp

GIVE = 1e-3  # [rad·m per unit of multiplier]


def merit(x, mu: float) -> float:
    return x.cost + x.penalty + mu * x.infeas


@pytest.fixture(scope="module")
def setup(stage):
    numbers = stage.numbers(EgoFrenet(0.0, 0.6, 0.05, 5.0), stage.corridor(-3.0, 3.0))
    x = stage.iterate(numbers, np.zeros(stage.n - 1), GIVE)
    qp = BandedQp(stage.nlp).solve(x, numbers.boxes, np.zeros((4, stage.n - 1), dtype=np.int8), GIVE, Budget(100),
                                   False, None)
    assert qp is not None
    return numbers, x, qp


def test_a_newton_step_on_a_convex_problem_is_taken_whole(stage, setup):
    numbers, x, qp = setup
    budget = Budget(100)
    taken = line_search(stage.nlp, numbers.call, numbers.boxes, x, qp, GIVE, 1.0, budget, True)
    assert taken.t == 1.0 and budget.spent == 1
    _, yd, yp, _, _, _ = qp.parts()
    assert taken.mu >= 1.5 * max(np.abs(yd).max(), np.abs(yp).max()) + 1.0  # μ above the multipliers
    assert merit(taken.point, taken.mu) < merit(x, taken.mu)
    assert taken.point.infeas < 1e-12  # a trial point is driven through the model: its rows hold
    np.testing.assert_allclose(taken.point.u, x.u + qp.parts()[0])


def test_an_overshoot_is_halved_until_the_merit_decreases(stage, setup):
    numbers, x, qp = setup
    overshoot = replace(qp, solution=qp.solution * 40.0)
    budget = Budget(100)
    taken = line_search(stage.nlp, numbers.call, numbers.boxes, x, overshoot, GIVE, 1.0, budget, True)
    assert 0.0 < taken.t < 1.0 and budget.spent == 1 + round(-np.log2(taken.t))
    assert merit(taken.point, taken.mu) < merit(x, taken.mu)


def test_a_spent_budget_takes_the_first_trial_point_as_it_is(stage, setup):
    numbers, x, qp = setup
    overshoot = replace(qp, solution=qp.solution * 40.0)
    budget = Budget(work=1)
    taken = line_search(stage.nlp, numbers.call, numbers.boxes, x, overshoot, GIVE, 1.0, budget, True)
    assert taken.t == 0.0 and budget.spent == 1
    np.testing.assert_allclose(taken.point.u, np.clip(x.u + 40.0 * qp.parts()[0], numbers.boxes.u_lo,
                                                       numbers.boxes.u_hi))
    unbounded = Budget(work=1)  # not `bounded` (the run's first iteration): it goes on, each try counted
    line_search(stage.nlp, numbers.call, numbers.boxes, x, overshoot, GIVE, 1.0, unbounded, False)
    assert 1 < unbounded.spent <= MAX_TRIAL_POINTS


def test_the_penalty_slope_is_the_curvature_penalty_s_derivative(stage):
    numbers = stage.numbers(EgoFrenet(0.0, 0.0, 0.0, 5.0), stage.corridor(-9.0, 9.0))
    u = 0.3 * np.cos(np.arange(stage.n - 1))  # kinks far beyond the curvature rows' bound
    x = stage.iterate(numbers, u, GIVE)
    assert x.bend > 0.01  # the rows' excess [rad·m]: the penalty is on
    rng = np.random.default_rng(0)
    du, dd, dp = (1e-2 * rng.standard_normal(stage.n - 1) for _ in range(3))
    h = 1e-6

    def penalty(t: float) -> float:
        return stage.nlp.evaluate(numbers.call, numbers.boxes, x.u + t * du, x.d + t * dd, x.phi + t * dp,
                                  GIVE).penalty

    assert penalty_slope(x, du, dd, dp, GIVE) == pytest.approx((penalty(h) - penalty(-h)) / (2 * h), rel=1e-5)
