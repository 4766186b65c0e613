"""The SQP's line search: backtracking along a QP step until the ℓ1 merit f + penalty + μ‖c‖₁ decreases enough
(Armijo), each trial point the inputs driven through the model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.model import Array
from services.optimizer.budget import Budget
from services.optimizer.problem import rollout
from services.optimizer.sqp.nlp import Boxes, CallData, Iterate, StageNlp, shift_down, shift_up
from services.optimizer.sqp.qp import QpStep

MAX_TRIAL_POINTS = 12
"""Trial points of one line search (halvings of the step) before the last is taken as it is."""
ARMIJO = 1e-4
"""The share of the merit's predicted decrease a trial point must achieve [-]."""


@dataclass(frozen=True)
class LineSearchStep:
    """The point a line search took (`point`), its step length `t` along the QP step [-] (0: none accepted, the
    last trial point taken as it is) and the merit's weight `mu` on the model rows' ‖c‖₁ from there on."""

    point: Iterate
    t: float
    mu: float


def line_search(nlp: StageNlp, call: CallData, b: Boxes, x: Iterate, qp: QpStep, give: float, mu: float,
                budget: Budget, bounded: bool) -> LineSearchStep:
    """The point along the QP step from x that the ℓ1 merit f + penalty + μ‖c‖₁ accepts (μ above the
    multipliers; backtracking until it decreases enough), its step length and μ. A trial point is the inputs
    u + t·Δu driven through the model (`problem.rollout`), not x + t·Δ: it satisfies the model rows, so the
    merit never refuses a good step for their second-order error — with the multipliers of an elastic
    corridor's slack (10⁶ and more) it refused every step longer than a few percent (the Maratos effect).
    Each trial point is a unit of the `budget`; once it is spent (`bounded`) the last one is taken as it is."""
    c = nlp.config
    lam2 = 2.0 * c.lambda_alpha
    du, yd, yp, _, dd, dp = qp.parts()
    step = max(np.abs(du).max(), np.abs(dd).max(), np.abs(dp).max())
    mu = max(mu, 1.5 * max(np.abs(yd).max(), np.abs(yp).max()) + 1.0)
    merit = x.cost + x.penalty + mu * x.infeas
    g_slack = lam2 * (np.minimum(x.d - b.lb, 0.0) + np.maximum(x.d - b.ub, 0.0))
    slope = min(float(x.g_u @ du + (x.g_d + g_slack) @ dd) + penalty_slope(x, du, dd, dp, give)
                - mu * x.infeas, 0.0)
    floor = 1e-12 * (abs(merit) + 1.0)  # a step at the round-off level of the merit is taken as it is
    t = 1.0
    for tries in range(MAX_TRIAL_POINTS):
        if bounded and tries and budget.exhausted():
            break
        budget.spend()
        u = np.clip(x.u + t * du, b.u_lo, b.u_hi)
        d, phi = rollout(call.d0, call.phi0, u, nlp.ds, nlp.ego.lr)
        trial = nlp.evaluate(call, b, u, d[1:], phi[1:], give)
        if trial.cost + trial.penalty + mu * trial.infeas <= merit + ARMIJO * t * slope + floor \
                or step <= c.step_tol:
            return LineSearchStep(trial, t, mu)
        t *= 0.5
    return LineSearchStep(trial, 0.0, mu)


def penalty_slope(x: Iterate, du: Array, dd: Array, dp: Array, give: float) -> float:
    """The curvature penalty's derivative along the step (Δu [rad], Δd [m], Δφ [rad]) at x; `give` its softness
    [rad·m per unit of multiplier]."""
    dh = du + shift_down(dp)
    slope = 0.0
    for i, excess in ((0, np.maximum(x.curv_g[0], 0.0)), (1, np.minimum(x.curv_g[1], 0.0))):
        j = x.curv_j[i]
        slope += float(excess @ (j[0] * shift_up(dh) + j[1] * dh + j[2] * dd))
    return slope / give
