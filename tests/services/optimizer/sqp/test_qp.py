"""One SQP iteration's QP on the banded KKT system (services/optimizer/sqp/qp.py): its step satisfies the
linearised model rows and the QP's stationarity, a crossed box is fixed on its bound, every pass is a unit of the
budget, and a matrix with a negative direction is told apart from a convex one."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.model import EgoFrenet
from services.optimizer.budget import Budget
from services.optimizer.sqp.active_set import BOX_U
from services.optimizer.sqp.nlp import shift_down, shift_up
from services.optimizer.sqp.qp import MAX_PASSES, STAGE, BandedQp, QpStep


@pytest.fixture(scope="module")
def qp(stage) -> BandedQp:
    return BandedQp(stage.nlp)


def free(stage) -> np.ndarray:
    return np.zeros((4, stage.n - 1), dtype=np.int8)


def step_from(stage, qp, numbers, u, act=None, budget=None, h_d0=None, boxes=None) -> QpStep:
    x = stage.iterate(numbers, u)
    step = qp.solve(x, numbers.boxes if boxes is None else boxes, free(stage) if act is None else act, 1.0,
                    Budget(10**6) if budget is None else budget, False, None, h_d0)
    assert step is not None
    return step


def test_the_parts_are_the_stage_ordered_unknowns():
    step = QpStep(np.arange(2.0 * STAGE), np.zeros((4, 2), dtype=np.int8), True)
    for j, part in enumerate(step.parts()):
        np.testing.assert_array_equal(part, [j, j + STAGE])


def test_the_step_satisfies_the_linearised_model_rows_and_the_qp_s_stationarity(stage, qp):
    numbers = stage.numbers(EgoFrenet(0.0, 0.5, 0.05, 5.0), stage.corridor(-3.0, 3.0))
    u = np.full(stage.n - 1, 0.002)
    x = stage.iterate(numbers, u)
    step = step_from(stage, qp, numbers, u)
    du, yd, yp, z, dd, dp = step.parts()
    j_du, j_pu, j_pp = stage.nlp.jacobian(x)
    np.testing.assert_allclose(dd - shift_down(dd) + j_du * (du + shift_down(dp)), -x.c_d, atol=1e-10)
    np.testing.assert_allclose(dp + j_pp * shift_down(dp) + j_pu * du, -x.c_p, atol=1e-10)
    # Gauss-Newton (no multipliers yet): H = diag(h_u, h_d); stationarity of the QP's Lagrangian in u and d
    np.testing.assert_allclose(x.h_u * du + x.g_u + j_du * yd + j_pu * yp, 0.0, atol=1e-8)
    np.testing.assert_allclose(x.h_d * dd + x.g_d + yd - shift_up(yd), 0.0, atol=1e-8)
    assert not step.active.any() and not z.any() and step.convex


def steering_right(stage):
    """An ego 1 m left of the corridor's centre line, its right turn's inputs held above −0.02 rad."""
    numbers = stage.numbers(EgoFrenet(0.0, 1.0, 0.0, 5.0), stage.corridor(-3.0, 3.0))
    return numbers, replace(numbers.boxes, u_lo=np.full(stage.n - 1, -0.02))


def test_a_box_the_step_would_cross_is_fixed_on_its_bound(stage, qp):
    numbers, tight = steering_right(stage)
    nk = stage.n - 1
    assert step_from(stage, qp, numbers, np.zeros(nk)).parts()[0].min() < -0.05  # without the box
    step = step_from(stage, qp, numbers, np.zeros(nk), boxes=tight)
    du = step.parts()[0]
    fixed = step.active[BOX_U] < 0
    assert fixed[:3].all() and not fixed[-10:].any()
    np.testing.assert_array_equal(du[fixed], -0.02)
    assert (du[~fixed] > -0.02).all()


def test_every_pass_is_a_unit_and_a_spent_budget_ends_the_qp_after_its_first_pass(stage, qp):
    numbers, tight = steering_right(stage)
    nk = stage.n - 1
    budget = Budget(10**6)
    settled = step_from(stage, qp, numbers, np.zeros(nk), budget=budget, boxes=tight)
    assert 2 <= budget.spent < MAX_PASSES  # the first pass free, the next ones with the box, settled
    again = qp.solve(stage.iterate(numbers, np.zeros(nk)), tight, settled.active, 1.0, Budget(10**6), False, None)
    assert again is not None and np.array_equal(again.active, settled.active)  # from its own set: one pass, the same
    spent = Budget(work=1, spent=1)
    cut = qp.solve(stage.iterate(numbers, np.zeros(nk)), tight, free(stage), 1.0, spent, True, None)
    assert cut is not None and spent.spent == 2
    np.testing.assert_array_equal(cut.solution, step_from(stage, qp, numbers, np.zeros(nk)).solution)


def test_a_non_finite_step_is_none(stage, qp):
    numbers = stage.numbers(EgoFrenet(0.0, 0.0, 0.0, 5.0))
    x = stage.iterate(numbers, np.zeros(stage.n - 1))
    broken = replace(x, g_u=np.full(stage.n - 1, np.nan))
    assert qp.solve(broken, numbers.boxes, free(stage), 1.0, Budget(10), False, None) is None


def test_a_risk_row_s_crest_in_its_exact_curvature_is_no_convex_qp(stage, qp):
    risk = np.full((1, stage.n), np.nan)
    risk[0, 15] = 0.0  # one knot of a row the straight path runs on
    numbers = stage.numbers(EgoFrenet(0.0, 0.0, 0.0, 5.0), stage.corridor(-3.0, 3.0), risk_d=risk)
    x = stage.iterate(numbers, np.zeros(stage.n - 1))
    assert x.h_d_exact.min() < 0.0 <= x.h_d_near.min()
    assert not step_from(stage, qp, numbers, np.zeros(stage.n - 1), h_d0=x.h_d_exact).convex
    assert step_from(stage, qp, numbers, np.zeros(stage.n - 1), h_d0=x.h_d_near).convex
