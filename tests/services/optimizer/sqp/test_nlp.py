"""The NLP at an SQP iterate (services/optimizer/sqp/nlp.py) against finite differences: the cost's gradient, the
model rows' Jacobian, the curvature rows' derivatives, and the QP Hessian's blocks held convex."""

from __future__ import annotations

import numpy as np
import pytest

from common.model import EgoFrenet
from services.optimizer.sqp.active_set import CURVATURE_PIECE
from services.optimizer.sqp.nlp import HESSIAN_FLOOR, shift_down, shift_up

H = 1e-6  # finite-difference step [rad, m]


def inputs(n: int) -> np.ndarray:
    return 0.04 * np.sin(np.arange(n - 1) / 3.0)


def risky(stage):
    risk = np.full((2, stage.n), np.nan)
    risk[0, 5:15] = 0.6
    risk[1, 18:26] = -0.4
    # a corridor wide enough that the path keeps off its slack pieces' kinks
    return stage.numbers(EgoFrenet(0.0, 0.2, 0.02, 5.0), stage.corridor(-5.0, 6.0), risk_d=risk,
                         delta_psi_ref=np.full(stage.n - 1, 0.01), previous=stage.straight_path(0.4))


def test_the_shifts_move_one_stage_and_fill_with_zero():
    a = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(shift_down(a), [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(shift_up(a), [2.0, 3.0, 0.0])


@pytest.mark.parametrize("ub", [6.0, 0.1])  # a path inside the corridor, and one that leaves it
def test_on_the_model_its_rows_hold_and_the_cost_is_the_nlp_s(stage, ub):
    risk = np.full((1, stage.n), np.nan)
    risk[0, 5:15] = 0.6
    numbers = stage.numbers(EgoFrenet(0.0, 0.2, 0.02, 5.0), stage.corridor(-5.0, ub), risk_d=risk,
                            previous=stage.straight_path(0.4))
    assert numbers.call.w_cons.min() > 0.0  # the consistency term weighs on every knot
    u = inputs(stage.n)
    x = stage.iterate(numbers, u)
    assert np.abs(x.c_d).max() < 1e-12 and np.abs(x.c_p).max() < 1e-12 and x.infeas < 1e-11
    c, call = stage.nlp.config, numbers.call
    gap = call.risk_d - x.d
    alpha = np.maximum(np.maximum(call.lb - x.d, x.d - call.ub), 0.0)  # the best slack α* for this d
    assert bool(alpha.max() > 0.1) == (ub < 1.0)
    expected = (c.q_u * u @ u + c.lambda_curve * np.sum(np.tan(u) ** 2) + c.q_d * call.w_open @ x.d**2
                + c.lambda_risk * call.w_open @ (x.d - call.centre) ** 2 + call.w_cons @ (x.d - call.prev_d) ** 2
                + c.lambda_dyn * np.sum(call.risk_w / (gap**2 + c.dyn_eps)) + c.lambda_alpha * alpha @ alpha)
    assert x.cost == pytest.approx(expected, rel=1e-12)


def test_the_cost_gradient_is_its_derivative(stage):
    numbers = risky(stage)
    u = inputs(stage.n)
    x = stage.iterate(numbers, u)
    nlp, b, call = stage.nlp, numbers.boxes, numbers.call
    for k in (0, 7, 20):
        du = np.zeros_like(u)
        du[k] = H
        plus, minus = nlp.evaluate(call, b, u + du, x.d, x.phi, 1.0), nlp.evaluate(call, b, u - du, x.d, x.phi, 1.0)
        assert (plus.cost - minus.cost) / (2 * H) == pytest.approx(x.g_u[k], rel=1e-6)
        dd = np.zeros_like(x.d)
        dd[k] = H
        plus, minus = nlp.evaluate(call, b, u, x.d + dd, x.phi, 1.0), nlp.evaluate(call, b, u, x.d - dd, x.phi, 1.0)
        assert (plus.cost - minus.cost) / (2 * H) == pytest.approx(x.g_d[k], rel=1e-6, abs=1e-9)
        # h_u is the exact second derivative of the u terms
        assert (plus.g_u[k] - x.g_u[k]) == pytest.approx(0.0, abs=1e-12)
        assert x.h_u[k] == pytest.approx(((nlp.evaluate(call, b, u + du, x.d, x.phi, 1.0).g_u[k]
                                           - nlp.evaluate(call, b, u - du, x.d, x.phi, 1.0).g_u[k]) / (2 * H)),
                                          rel=1e-6)


def test_the_model_rows_jacobian_is_their_derivative(stage):
    numbers = risky(stage)
    u = inputs(stage.n)
    x = stage.iterate(numbers, u)
    nlp, b, call = stage.nlp, numbers.boxes, numbers.call
    j_du, j_pu, j_pp = nlp.jacobian(x)
    k = 10
    du = np.zeros_like(u)
    du[k] = H
    plus, minus = nlp.evaluate(call, b, u + du, x.d, x.phi, 1.0), nlp.evaluate(call, b, u - du, x.d, x.phi, 1.0)
    assert (plus.c_d[k] - minus.c_d[k]) / (2 * H) == pytest.approx(j_du[k], rel=1e-6)
    assert (plus.c_p[k] - minus.c_p[k]) / (2 * H) == pytest.approx(j_pu[k], rel=1e-6)
    dphi = np.zeros_like(x.phi)
    dphi[k - 1] = H  # φ_k, the state stage k starts from
    plus, minus = nlp.evaluate(call, b, u, x.d, x.phi + dphi, 1.0), nlp.evaluate(call, b, u, x.d, x.phi - dphi, 1.0)
    assert (plus.c_d[k] - minus.c_d[k]) / (2 * H) == pytest.approx(j_du[k], rel=1e-6)  # ∂/∂φ_k = ∂/∂u_k
    assert (plus.c_p[k] - minus.c_p[k]) / (2 * H) == pytest.approx(j_pp[k], rel=1e-6)


def test_the_curvature_rows_derivatives_are_theirs(stage):
    numbers = risky(stage)
    x = stage.iterate(numbers, inputs(stage.n))
    nlp, b = stage.nlp, numbers.boxes
    h = x.phi_from + x.u
    k = 12
    for side in (0, 1):
        for which, bump in ((0, "next"), (1, "prev"), (2, "d")):
            dh, dd = np.zeros_like(h), np.zeros_like(x.d)
            if bump == "next":
                dh[k + 1] = H
            elif bump == "prev":
                dh[k] = H
            else:
                dd[k] = H

            def rows(sign: float, dh=dh, dd=dd, side=side):
                hh = h + sign * dh
                g, _ = nlp.curvature(b, hh, x.d + sign * dd, np.tan(hh), 1.0 / np.cos(hh))
                return g[side, k]

            assert (rows(1.0) - rows(-1.0)) / (2 * H) == pytest.approx(x.curv_j[side, which, k], rel=1e-5)
    assert x.curv_g[0, -1] == -np.inf and x.curv_g[1, -1] == np.inf  # the last stage has no row


def test_the_hessian_blocks_are_held_convex(stage):
    numbers = risky(stage)
    x = stage.iterate(numbers, inputs(stage.n))
    h_u, h_up, h_p = stage.nlp.hessian(x, None)  # Gauss-Newton: the cost's own
    np.testing.assert_array_equal(h_u, x.h_u)
    assert not h_up.any() and not h_p.any()
    y = (np.full(stage.n - 1, 5e3), np.full(stage.n - 1, -5e3))  # multipliers large enough to bend it concave
    h_u, h_up, h_p = stage.nlp.hessian(x, y)
    for k in range(1, stage.n - 1):
        block = np.array([[h_u[k], h_up[k]], [h_up[k], h_p[k - 1]]])
        assert np.linalg.eigvalsh(block).min() >= HESSIAN_FLOOR * x.h_u[k] * (1 - 1e-9)
    assert h_up[0] == 0.0 and h_p[-1] == 0.0


def test_the_kkt_residual_is_the_lagrangian_s_gradient_scaled(stage):
    numbers = stage.numbers(EgoFrenet(0.0, 0.0, 0.0, 5.0), stage.corridor(-1.0, 1.0))
    nk = stage.n - 1
    x = stage.iterate(numbers, np.zeros(nk))
    act = np.zeros((4, nk), dtype=np.int8)
    zero = np.zeros(nk)
    assert stage.nlp.kkt_residual(x, numbers.boxes, zero, zero, zero, act) == 0.0  # the straight path: stationary
    x = stage.iterate(numbers, np.full(nk, 0.01))
    residual = stage.nlp.kkt_residual(x, numbers.boxes, zero, zero, zero, act)
    scale = max(1.0, np.abs(x.g_u).max(), np.abs(x.g_d).max())
    assert residual == pytest.approx(max(np.abs(x.g_u).max(), np.abs(x.g_d).max()) / scale)
    act[CURVATURE_PIECE] = -1  # the lower row's derivatives with its multiplier: nothing without one
    assert stage.nlp.kkt_residual(x, numbers.boxes, zero, zero, zero, act) == residual
