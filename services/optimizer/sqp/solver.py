"""The PO NLP (services/optimizer/problem.py) solved by a banded Newton-SQP: numpy + LAPACK on the
stage-ordered KKT system, the default solver (same optimum as IPOPT, `fcp bench optimizer` compares them).
The iterations and the starts are here; each iteration's QP is `qp.py`'s, its line search `line_search.py`'s."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from common.model import (
    Array,
    PathStatus,
)
from common.scenario import Vehicle
from services.optimizer.budget import Budget
from services.optimizer.config import OptimizerConfig
from services.optimizer.outcome import fallback_solution, guarded_solve
from services.optimizer.problem import (
    FrenetSolution,
    NlpData,
    PathProblem,
    rollout,
)
from services.optimizer.sqp.active_set import BOX_U, SLACK_PIECE, slack_rule
from services.optimizer.sqp.line_search import line_search
from services.optimizer.sqp.nlp import RISK_STEP, Boxes, CallData, Iterate, StageNlp
from services.optimizer.sqp.qp import BandedQp, QpStep
from services.optimizer.sqp.starts import other_sides

_MODEL_TOL = 1e-8  # [m, rad] ‖c‖₁ of the model rows and of the curvature rows' excess at a converged point
# The curvature rows are exact penalties of weight 1/(2·give), give = ROW_GIVE·Δs² [rad·m per unit of multiplier]
# to start with (soft: a stiff one makes the active set of the boxes on u thrash), tightened by _ROW_TIGHTEN (with
# inputs at their boxes _ROW_TIGHTEN_BOXED) while a
# converged point leaves a row by more than a tenth of the room κ_max − κ_lim, down to _ROW_GIVE_MIN·Δs².
# A row left at a converged point is one the corridor's slack (λ_α) pulls against: its excess shrinks far more slowly
# than the give (×0.27 for ×10⁻³ in a SLACKED cycle of stalled_centre), so a tightening is a large one, 10⁻⁶: one
# re-convergence of 2–3 iterations where steps of 10⁻³ took two (10–13 iterations a cycle); with inputs at their
# boxes a step of 10⁻³ already makes their active set thrash (test_curvature_limit_active_same_path)
ROW_GIVE = 1e-3
_ROW_TIGHTEN = 1e-6
_ROW_TIGHTEN_BOXED = 1e-2
_ROW_GIVE_MIN = 1e-11
_STALL, _STALL_GAIN = 1000000, 1e-5  # a run whose merit fell by less than this share over that many iterations has stalled
_EXACT_FIRST = True
_FIRST_RUN = 12  # iterations of the first run, with risk rows, before the other sides are tried


class SqpPathSolver:
    """The same NLP, solved by SQP on its banded KKT system (numpy + one LAPACK gbsv per QP pass).

    α is eliminated exactly: for a given d the best slack is α* = max(0, d_lb − d, d − d_ub), so
    λ_α α² becomes a one-sided quadratic (the "slack piece"), and the NLP is elastic (no bound on α), so a QP
    always has a solution. What is left are the model rows, boxes on u and φ and the curvature rows. Each SQP
    iteration solves its QP exactly by a primal-dual active set over the boxes, the curvature rows and the
    slack pieces (warm-started from the last one); each pass is one banded LU of the KKT matrix of size
    6(n−1), half-bandwidth 4: O(n) and a few dozen numpy calls. The QP Hessian is the cost's (the
    dynamic-risk term's negative curvature clipped) without the model rows' curvature — Gauss-Newton, convex,
    so every QP has one solution and its step descends the ℓ1 merit f + μ‖c‖₁ that the line search checks;
    that changes the steps, not the stationary point. It starts from the previous path shifted onto the new
    knots (`PathProblem.previous`), so a cycle typically needs 1–4 iterations; with risk rows it also starts
    from that path pushed to each side of the costliest rows and keeps the cheapest minimum. It stops on the
    KKT residual (`kkt_tol`), and once its `Budget` is spent (`work_budget` units of work, and a deadline where
    a clock is passed in; checked before each QP pass and trial point, each run's first iteration whole) with a
    FALLBACK whose path is its last iterate driven through the model (or the previous path, whichever
    stays in the corridor longer), stopped where it leaves the corridor.
    """

    name = "sqp"

    def __init__(self, config: OptimizerConfig, ego: Vehicle, n: int, ds: float):
        if n < 3 or not ds > 0:
            raise ValueError(f"need n ≥ 3 knots and Δs > 0, got n={n}, ds={ds}")
        if config.q_u + config.lambda_curve <= 0:
            raise ValueError("sqp needs q_u + λ_curve > 0 (a convex QP in u)")
        self.config = config
        self.ego = ego
        self.n = n
        self.ds = float(ds)
        self.nlp = StageNlp(config, ego, self.ds, n - 1)
        self.qp = BandedQp(self.nlp)

    def solve(self, problem: PathProblem) -> FrenetSolution:
        return guarded_solve(self, problem, self._solve)

    def _solve(self, problem: PathProblem, data: NlpData) -> FrenetSolution:
        c = self.config
        t0 = time.perf_counter()
        budget = Budget.for_call(c) if problem.budget is None else problem.budget
        b, call = self.nlp.boxes(data), self.nlp.call_data(data)
        lb, ub = b.lb, b.ub
        # The risk terms make the NLP non-convex: each risk row can be passed on either side, and the start decides
        # which minimum the iterations reach. So once the guess has converged, a path that passes a risk row that
        # weighs on it within SIDE_GAP ego widths (starts.py) is tried from the other side too (the guess pushed
        # past that row), and the cheapest converged minimum is kept; the budget bounds all runs together.
        # A first run that has not converged within _FIRST_RUN iterations is on a crest more often than not (it
        # creeps over it): the other sides are tried first, then it goes on from where it is.
        cap = min(c.max_iter, c.sqp_max_iter)
        risky = len(call.risk_d) > 0
        best = self._iterate(call, b, data, data.guess_u, data.guess_d[1:], data.guess_phi[1:], budget,
                             min(cap, _FIRST_RUN) if risky else cap)
        iterations = best.iterations
        starts = other_sides(self.nlp, call, b, data, best.x) if risky else []
        if risky and not best.converged and best.why == "no convergence":
            starts.append((best.x.u, best.x.d, best.x.phi))
        for start in starts:
            if budget.exhausted():
                break
            run = self._iterate(call, b, data, *start, budget, cap)
            iterations += run.iterations
            if run.converged and (not best.converged or run.x.cost < best.x.cost):
                best = run
        tried = len(starts)
        x = best.x
        if not best.converged:
            d, phi = rollout(data.d0, data.phi0, x.u, self.ds, self.ego.lr)
            return fallback_solution(problem, self.name, f"sqp: {best.why} after {iterations} iterations",
                                     iterations=iterations, solve_ms=1e3 * (time.perf_counter() - t0),
                                     alpha_max=c.alpha_max, candidate=(d, phi, x.u.copy()))
        alpha = np.r_[0.0, np.maximum(np.maximum(lb - x.d, x.d - ub), 0.0)]
        notes = [f"converged in {iterations} iterations"]
        if tried:
            notes.append(f"best of {tried + 1} starts")
        if data.open_knots < self.n:
            notes.append(f"planned to the first blocked knot, {self.n - data.open_knots} knots past it free")
        return FrenetSolution(
            status=PathStatus.OPTIMAL,  # converged: honest_status says what it is
            s=data.s, d=np.r_[data.d0, x.d], phi=np.r_[data.phi0, x.phi], u=x.u, alpha=alpha, cost=x.cost,
            iterations=iterations, solve_ms=1e3 * (time.perf_counter() - t0), max_slack=float(alpha.max()),
            solver=self.name, message="; ".join(notes),
        )

    def _iterate(self, call: CallData, b: Boxes, data: NlpData, u0: Array, d0: Array, phi0: Array, budget: Budget,
                 max_iter: int) -> _Run:
        """SQP iterations from (u0, d0, φ0) until the KKT residual is below `kkt_tol` with the curvature rows
        held (`ROW_GIVE`), `max_iter` iterations, or the `budget` is spent (at least one iteration whole, checked
        between the QP's passes and the line search's trial points too)."""
        c, nk, ds2 = self.config, self.nlp.nk, self.ds * self.ds
        lb, ub = b.lb, b.ub
        give = ROW_GIVE * ds2
        x = self.nlp.evaluate(call, b, np.clip(u0, b.u_lo, b.u_hi), d0, np.clip(phi0, -b.phi_max, b.phi_max), give)
        act = np.zeros((4, nk), dtype=np.int8)
        act[SLACK_PIECE] = slack_rule(x.d, lb, ub, act[SLACK_PIECE])
        mu = 1.0
        multipliers: tuple[Array, Array] | None = None
        merits: list[float] = []
        steps: list[float] = []
        near = False  # the last step moved d less than half of RISK_STEP·Δs
        iterations, why = 0, "no convergence"
        for iterations in range(1, max_iter + 1):
            if iterations > 1 and budget.exhausted():
                return _Run(x, False, iterations - 1, budget.why())
            taken: tuple[QpStep, Iterate] | None = None
            exact_first = _EXACT_FIRST and near and bool(np.any(x.h_d_exact < x.h_d_near))
            for h_d0 in ((x.h_d_exact, x.h_d_near) if exact_first else (x.h_d_near if near else x.h_d,)):
                # near a solution on a risk row's crest the exact curvature first (a Newton step, where the clipped
                # one only creeps), kept only if the merit takes it whole (a step towards a saddle it does not)
                qp = self.qp.solve(x, b, act, give, budget, iterations > 1, multipliers, h_d0)
                if qp is None or (h_d0 is x.h_d_exact and not qp.convex):
                    continue  # a step towards a saddle: the clipped curvature's instead
                searched = line_search(self.nlp, call, b, x, qp, give, mu, budget, iterations > 1)
                mu = searched.mu
                taken = (qp, searched.point)
                if searched.t == 1.0:
                    break
            if taken is None:
                why = "singular KKT matrix"
                break
            if iterations > 1 and budget.exhausted():
                return _Run(x, False, iterations - 1, budget.why())
            qp, trial = taken
            new = qp.active
            du, yd, yp, zz, dd, dp = qp.parts()
            multipliers = (yd.copy(), yp.copy())
            near = bool(np.abs(dd).max() < 0.5 * RISK_STEP * self.ds)
            step = max(np.abs(du).max(), np.abs(dd).max(), np.abs(dp).max())
            x = trial
            merits.append(x.cost + x.penalty + mu * x.infeas)
            steps.append(step)
            if (len(merits) > _STALL and merits[-1 - _STALL] - merits[-1] <= _STALL_GAIN * (abs(merits[-1]) + 1.0)
                    and steps[-1] > 0.8 * steps[-1 - _STALL]):
                # creeping, the steps no shorter but the merit no lower (a start on a risk row's crest, where the
                # clipped curvature keeps the steps short): another start, or the budget, is better spent
                return _Run(x, False, iterations, "stalled")
            settled = np.array_equal(new, act)
            act = new
            if settled and x.infeas <= _MODEL_TOL and self.nlp.kkt_residual(x, b, yd, yp, zz, act) <= c.kkt_tol:
                if x.bend <= b.curv_tol or give <= _ROW_GIVE_MIN * ds2:
                    return _Run(x, True, iterations, "converged")
                # a row still left by more than its tolerance: a stiffer penalty, from here (in smaller steps where
                # inputs sit at their boxes: there a much stiffer one makes the active set thrash)
                give *= _ROW_TIGHTEN_BOXED if act[BOX_U].any() else _ROW_TIGHTEN
                x = self.nlp.evaluate(call, b, x.u, x.d, x.phi, give)
                merits.clear()  # another merit function
                steps.clear()
        return _Run(x, False, iterations, why)


@dataclass(frozen=True)
class _Run:
    """The end of one SQP run from one start."""

    x: Iterate
    converged: bool
    iterations: int
    why: str
