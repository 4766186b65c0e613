"""The PO NLP (services/optimizer/problem.py) solved by a banded Newton-SQP: numpy + LAPACK on the
stage-ordered KKT system, the default solver (same optimum as IPOPT, `fcp bench optimizer` compares them)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import get_lapack_funcs

from common.model import (
    Array,
    PathStatus,
)
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.problem import (
    SLACK_TOL,
    FrenetSolution,
    NlpData,
    PathProblem,
    fallback_solution,
    guarded_solve,
)

# -- banded Newton-SQP ------------------------------------------------------------------------
# KKT unknowns per stage k: u_k, y_d,k, y_φ,k, d_{k+1}, φ_{k+1} (y = multipliers of the two
# model rows); in this order every row couples only unknowns at most 3 places away.
_STAGE = 5
_HALF_BAND = 3
_QP_PASSES = 12  # active-set passes per QP; one banded solve each
_LINE_SEARCH = 12  # halvings of the step before it is taken as it is
_ARMIJO = 1e-4
_SET_TOL = 1e-10  # [m, rad] a bound counts as crossed beyond this
_MODEL_TOL = 1e-8  # [m, rad] ‖c‖₁ of the model rows at a converged point
_CURVATURE_FLOOR = 0.1  # the risk terms may lower the QP Hessian in d to this share of its convex part
_HOMOTOPIES = 2  # risk rows passed on each side by a start of their own
_SIDE_GAP = 1.0  # [m] least distance of such a start from its risk row
_SIDE_RAMP = 10  # knots over which such a start leaves and rejoins the guess
_cpu_clock = time.thread_time  # the clock of `max_cpu_time` [s]: this thread's CPU time, as IPOPT's limit


@dataclass(frozen=True)
class _Boxes:
    """Boxes of the α-free NLP: u_lo ≤ u ≤ u_hi [rad], d_lo ≤ d ≤ d_hi [m], |φ| ≤ φ_max [rad],
    and the corridor lb ≤ d ≤ ub [m] beyond which the slack piece is paid."""

    u_lo: Array
    u_hi: Array
    d_lo: Array
    d_hi: Array
    phi_max: float
    lb: Array
    ub: Array


@dataclass(frozen=True)
class _Point:
    """An SQP iterate (u, d, φ over the stages) with its model rows c_d, c_φ and cost f.

    `g_*`/`h_*` are the gradient and Hessian diagonal of f without the slack term, which the
    QP adds exactly (piecewise) where it is active; `infeas` is ‖c‖₁ of the model rows;
    `phi_from`, `tan_h`, `sec_h` (φ_k, tan and sec of φ_k + u_k) give the Jacobian.
    """

    u: Array
    d: Array
    phi: Array
    c_d: Array
    c_p: Array
    phi_from: Array
    tan_h: Array
    sec_h: Array
    sin_u: Array
    cost: float
    g_u: Array
    h_u: Array
    g_d: Array
    h_d: Array
    infeas: float


@dataclass(frozen=True)
class _Call:
    """One problem's numbers on the stages k = 1..n−1, as the SQP iterations use them."""

    d0: float
    phi0: float
    centre: Array
    prev_d: Array
    w_cons: Array  # λ_consistency where the previous path covers the knot [1/m²]
    lb: Array
    ub: Array
    risk_d: Array  # (rows in use, n−1)
    risk_w: Array
    h_d_base: Array  # Hessian of the quadratic d terms


ActiveSet = NDArray[np.int8]
"""Per stage −1 (at the lower bound), 0 (free) or +1 (at the upper bound)."""


def _box_rule(value: Array, lo: Array | float, hi: Array | float, current: ActiveSet, force: Array) -> ActiveSet:
    """Primal-dual active-set update (−1 lower, 0 free, +1 upper): a free variable past a bound
    is fixed there; a fixed one is released when its multiplier (the Lagrangian gradient
    `force`) has the wrong sign."""
    new = (value > hi + _SET_TOL).view(np.int8) - (value < lo - _SET_TOL).view(np.int8)
    keep = ((current < 0) & (force >= 0.0)) | ((current > 0) & (force <= 0.0))
    return np.where(keep, current, new)


def _slack_rule(value: Array, lb: Array, ub: Array, current: ActiveSet) -> ActiveSet:
    """The slack piece is modelled where d is past the corridor bound (held a hair inside it)."""
    hi = (value > ub + np.where(current > 0, -_SET_TOL, _SET_TOL)).view(np.int8)
    return hi - (value < lb - np.where(current < 0, -_SET_TOL, _SET_TOL)).view(np.int8)


class SqpPathSolver:
    """The same NLP, solved by SQP on its banded KKT system (numpy + one LAPACK gbsv per QP pass).

    α is eliminated exactly: for a given d the best slack is α* = max(0, d_lb − d, d − d_ub), so
    λ_α α² becomes a one-sided quadratic (the "slack piece") and 0 ≤ α ≤ ᾱ the box
    d_lb − ᾱ ≤ d ≤ d_ub + ᾱ — the minimisers are IPOPT's. What is left are the model rows and
    boxes on u, d, φ. Each SQP iteration solves its QP exactly by a primal-dual active set over
    the boxes and slack pieces (warm-started from the last one); each pass is one banded LU of
    the KKT matrix of size 5(n−1), half-bandwidth 3: O(n) and a few dozen numpy calls. The QP
    Hessian is the cost's (the dynamic-risk term's negative curvature clipped at 0) without the
    model rows' curvature — Gauss-Newton, convex, so every QP has one solution and its step
    descends the ℓ1 merit f + μ‖c‖₁ that the line search checks; that changes the steps, not
    the stationary point. It starts from the previous path shifted onto the new knots
    (`PathProblem.previous`), so a cycle typically needs 1–4 iterations; with risk rows it also
    starts from that path pushed to each side of the costliest rows and keeps the cheapest
    minimum. It stops on the KKT residual (`kkt_tol`), and at `max_cpu_time` of this thread's
    CPU time with a FALLBACK.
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
        nk = n - 1
        self._nk = nk
        self._size = _STAGE * nk
        k = np.arange(nk)
        iu, iyd, iyp, i_d, ip = (_STAGE * k + j for j in range(_STAGE))
        ip_prev, id_prev = ip[:-1], i_d[:-1]  # φ_k, d_k of stage k ≥ 1
        iyd1, iyp1 = iyd[1:], iyp[1:]
        # KKT entries in the order `_qp` lists their values: the diagonal of H, then J and Jᵀ.
        diag = [(iu, iu), (ip, ip), (i_d, i_d)]
        jac = [(iyd, iu), (iyd1, id_prev), (iyd1, ip_prev), (iyd, i_d), (iyp, iu), (iyp1, ip_prev), (iyp, ip)]
        rows = np.concatenate([r for r, _ in diag] + [r for r, _ in jac] + [c for _, c in jac])
        cols = np.concatenate([c for _, c in diag] + [c for _, c in jac] + [r for r, _ in jac])
        b = _HALF_BAND
        self._flat = (2 * b + rows - cols) * self._size + cols  # gbsv band storage, ldab = 3b + 1
        # The primal unknown (u: 0..nk−1, d: nk.., φ: 2nk..) whose stationarity row holds each
        # entry; 3nk stands for a model row, which is never fixed.
        owner = np.full(self._size, 3 * nk)
        owner[iu], owner[i_d], owner[ip] = k, nk + k, 2 * nk + k
        self._row_owner = owner[rows]
        self._diag = np.concatenate([k, 2 * nk + k, nk + k])  # value positions of the u, d, φ diagonals
        self._gbsv = get_lapack_funcs("gbsv", (np.empty(1),))

    # -- the NLP's pieces, vectorised over the stages -----------------------------------------
    def _point(self, data: _Call, u: Array, d: Array, phi: Array) -> _Point:
        ds, c, nk = self.ds, self.config, self._nk
        phi_from = np.empty(nk)
        phi_from[0] = data.phi0
        phi_from[1:] = phi[:-1]
        d_from = np.empty(nk)
        d_from[0] = data.d0
        d_from[1:] = d[:-1]
        h = phi_from + u
        tan_h = np.tan(h)
        sec_h = 1.0 / np.cos(h)
        sin_u = np.sin(u)
        c_d = d - d_from - ds * tan_h
        c_p = phi - phi_from - (ds / self.ego.lr) * sin_u * sec_h
        tan_u = np.tan(u)
        tan2_u = tan_u * tan_u
        cost = c.q_u * (u @ u) + c.lambda_curve * tan2_u.sum()
        g_u = 2.0 * c.q_u * u + (2.0 * c.lambda_curve) * tan_u * (1.0 + tan2_u)
        h_u = 2.0 * c.q_u + (2.0 * c.lambda_curve) * (1.0 + tan2_u) * (1.0 + 3.0 * tan2_u)
        w_cons = data.w_cons
        off_c, off_p = d - data.centre, d - data.prev_d
        alpha = np.maximum(np.maximum(data.lb - d, d - data.ub), 0.0)
        cost += c.q_d * (d @ d) + c.lambda_risk * (off_c @ off_c) + w_cons @ (off_p * off_p)
        cost += c.lambda_alpha * (alpha @ alpha)
        g_d = 2.0 * (c.q_d * d + c.lambda_risk * off_c + w_cons * off_p)
        h_d = data.h_d_base
        if len(data.risk_d):
            gap = data.risk_d - d
            q = gap * gap + c.dyn_eps
            wq = data.risk_w / q
            cost += c.lambda_dyn * float(wq.sum())
            wq_q = wq / q
            g_d = g_d + (2.0 * c.lambda_dyn) * (wq_q * gap).sum(axis=0)
            curv = (wq_q * (6.0 * gap * gap - 2.0 * c.dyn_eps) / q).sum(axis=0)
            h_d = np.maximum(h_d + c.lambda_dyn * curv, _CURVATURE_FLOOR * h_d)
        infeas = float(np.abs(c_d).sum() + np.abs(c_p).sum())
        return _Point(u, d, phi, c_d, c_p, phi_from, tan_h, sec_h, sin_u, float(cost), g_u, h_u, g_d, h_d, infeas)

    def _qp(self, x: _Point, b: _Boxes, act: ActiveSet) -> tuple[Array, ActiveSet] | None:
        """The SQP step from x: the QP solution (Δu, y_d, y_φ, Δd, Δφ interleaved) and its active
        set (rows u, d, φ, slack piece; −1/0/+1 per stage), starting from `act`."""
        nk = self._nk
        lam2 = 2.0 * self.config.lambda_alpha
        j_du, j_pu, j_pp = self._jacobian(x)
        ones = np.ones(nk)
        jac = np.concatenate([j_du, -ones[1:], j_du[1:], ones, j_pu, j_pp[1:], ones])
        # The matrix without the slack pieces and fixed rows, in gbsv band storage; each pass
        # copies it and changes only the d diagonal and the fixed rows.
        ab_base = np.zeros((3 * _HALF_BAND + 1, self._size))
        ab_flat = ab_base.reshape(-1)
        ab_flat[self._flat] = np.concatenate([x.h_u, np.zeros(nk), x.h_d, jac, jac])
        j_du1 = np.zeros(nk)
        j_du1[:-1] = j_du[1:]
        j_pp1 = np.zeros(nk)
        j_pp1[:-1] = j_pp[1:]
        rhs = np.empty(self._size)
        rhs[1::_STAGE] = -x.c_d
        rhs[2::_STAGE] = -x.c_p
        fixed = np.zeros(3 * nk + 1, dtype=bool)
        y1 = np.zeros((2, nk))
        flat_d = self._flat[self._diag[nk : 2 * nk]]
        states = True
        for _ in range(_QP_PASSES):
            act_u, act_d, act_p, pen = act
            pen_on = pen != 0
            h_d = x.h_d + lam2 * pen_on
            g_d = x.g_d
            if pen_on.any():
                g_d = g_d + lam2 * np.where(pen < 0, x.d - b.lb, np.where(pen > 0, x.d - b.ub, 0.0))
            ab = ab_base.copy()
            flat = ab.reshape(-1)
            flat[flat_d] = h_d
            np.not_equal(act[:3].ravel(), 0, out=fixed[:-1])
            if fixed.any():
                flat[self._flat[fixed[self._row_owner]]] = 0.0
                flat[self._flat[self._diag[fixed[:-1]]]] = 1.0
            if act_u.any():
                rhs[0::_STAGE] = np.where(act_u < 0, b.u_lo - x.u, np.where(act_u > 0, b.u_hi - x.u, -x.g_u))
            else:
                rhs[0::_STAGE] = -x.g_u
            if act_d.any() or act_p.any():
                rhs[3::_STAGE] = np.where(act_d < 0, b.d_lo - x.d, np.where(act_d > 0, b.d_hi - x.d, -g_d))
                rhs[4::_STAGE] = np.where(act_p < 0, -b.phi_max - x.phi,
                                          np.where(act_p > 0, b.phi_max - x.phi, 0.0))
            else:
                rhs[3::_STAGE] = -g_d
                rhs[4::_STAGE] = 0.0
            _, _, sol, info = self._gbsv(_HALF_BAND, _HALF_BAND, ab, rhs.copy(), overwrite_ab=1, overwrite_b=1)
            if info != 0 or not np.isfinite(sol).all():
                if not states or not (act_d.any() or act_p.any()):
                    return None
                # Boxes on a state and on the inputs that drive it can over-determine the
                # model rows; drop the state boxes for this QP (the line search clips them).
                states = False
                act = act.copy()
                act[1:3] = 0
                continue
            du, yd, yp, dd, dp = (sol[j::_STAGE] for j in range(_STAGE))
            # Lagrangian gradient of the QP at its solution: the multiplier of each fixed row.
            y1[0, :-1], y1[1, :-1] = yd[1:], yp[1:]
            new = np.zeros_like(act)
            # The boxes rarely hold: skip the rule where none does and the step stays inside.
            u_new, d_new, p_new = x.u + du, x.d + dd, x.phi + dp
            if act_u.any() or not ((u_new >= b.u_lo).all() and (u_new <= b.u_hi).all()):
                new[0] = _box_rule(u_new, b.u_lo, b.u_hi, act_u, x.h_u * du + x.g_u + j_du * yd + j_pu * yp)
            inside = (d_new >= b.d_lo).all() and (d_new <= b.d_hi).all() and np.abs(p_new).max() <= b.phi_max
            if states and (act_d.any() or act_p.any() or not inside):
                new[1] = _box_rule(d_new, b.d_lo, b.d_hi, act_d, h_d * dd + g_d + yd - y1[0])
                new[2] = _box_rule(p_new, -b.phi_max, b.phi_max, act_p, yp + j_du1 * y1[0] + j_pp1 * y1[1])
            new[3] = _slack_rule(d_new, b.lb, b.ub, pen)
            if np.array_equal(new, act):
                return sol, act
            act = new
        return sol, act

    def solve(self, problem: PathProblem) -> FrenetSolution:
        return guarded_solve(self, problem, self._solve)

    def _solve(self, problem: PathProblem, data: NlpData) -> FrenetSolution:
        c = self.config
        t0 = time.perf_counter()
        deadline = _cpu_clock() + c.max_cpu_time
        lb, ub = data.d_lb[1:], data.d_ub[1:]
        b = _Boxes(data.u_lo, data.u_hi, lb - c.alpha_max, ub + c.alpha_max, c.phi_max, lb, ub)
        w_cons = c.lambda_consistency * data.prev_w[1:]
        call = _Call(
            data.d0, data.phi0, data.centre[1:], data.prev_d[1:], w_cons, lb, ub,
            data.risk_d[: data.n_risk, 1:], data.risk_w[: data.n_risk, 1:],
            2.0 * (c.q_d + c.lambda_risk + w_cons),
        )
        # The risk terms make the NLP non-convex: each risk row can be passed on either side, and
        # the start decides which minimum the iterations reach (and a start on a row's crest
        # converges slowly: the QP keeps only the convex part of its curvature). So the guess is
        # pushed clear of each risk row that weighs on it, once to each side, and the cheapest
        # converged minimum is kept; the CPU-time limit bounds all runs together.
        best: _Run | None = None
        iterations = 0
        starts = self._side_starts(call, b, data.guess_u, data.guess_d[1:], data.guess_phi[1:])
        for start in starts:
            if best is not None and _cpu_clock() >= deadline:
                break
            run = self._iterate(call, b, *start, deadline, min(c.max_iter, c.sqp_max_iter))
            iterations += run.iterations
            if best is None or (run.converged and (not best.converged or run.x.cost < best.x.cost)):
                best = run
        tried = len(starts) - 1
        assert best is not None  # the guess itself is always one of the starts
        solve_ms = 1e3 * (time.perf_counter() - t0)
        x = best.x
        if not best.converged:
            return fallback_solution(problem, self.name, f"sqp: {best.why} after {iterations} iterations",
                                     iterations=iterations, solve_ms=solve_ms)
        alpha = np.r_[0.0, np.maximum(np.maximum(lb - x.d, x.d - ub), 0.0)]
        d, phi = np.r_[data.d0, x.d], np.r_[data.phi0, x.phi]
        cor = problem.corridor
        excess = np.maximum(np.asarray(cor.d_lb) - d, d - np.asarray(cor.d_ub))[1:]
        max_slack = float(max(alpha.max(), excess.max(initial=0.0)))
        status = PathStatus.OPTIMAL if max_slack <= SLACK_TOL else PathStatus.SLACKED
        notes = [f"converged in {iterations} iterations"]
        if tried:
            notes.append(f"best of {tried + 1} starts")
        if data.blocked_knots:
            notes.append(f"{data.blocked_knots} blocked knots at midpoint")
        return FrenetSolution(
            status=status, s=data.s, d=d, phi=phi, u=x.u, alpha=alpha, cost=x.cost,
            iterations=iterations, solve_ms=solve_ms, max_slack=max_slack, solver=self.name,
            message="; ".join(notes),
        )

    def _iterate(self, call: _Call, b: _Boxes, u0: Array, d0: Array, phi0: Array, deadline: float,
                 max_iter: int) -> _Run:
        """SQP iterations from (u0, d0, φ0) until the KKT residual is below `kkt_tol`, `max_iter`
        iterations, or the CPU-time `deadline` (a `_cpu_clock` reading [s])."""
        c, nk = self.config, self._nk
        lb, ub = b.lb, b.ub
        x = self._point(call, np.clip(u0, b.u_lo, b.u_hi), np.clip(d0, b.d_lo, b.d_hi),
                        np.clip(phi0, -b.phi_max, b.phi_max))
        act = np.zeros((4, nk), dtype=np.int8)
        act[3] = _slack_rule(x.d, lb, ub, act[3])
        lam2 = 2.0 * c.lambda_alpha
        mu = 1.0
        iterations, why = 0, "no convergence"
        for iterations in range(1, max_iter + 1):
            if iterations > 1 and _cpu_clock() >= deadline:
                return _Run(x, False, iterations - 1, f"time limit {c.max_cpu_time:g} s")
            qp = self._qp(x, b, act)
            if qp is None:
                why = "singular KKT matrix"
                break
            sol, new = qp
            du, yd, yp, dd, dp = (sol[j::_STAGE] for j in range(_STAGE))
            step = max(np.abs(du).max(), np.abs(dd).max(), np.abs(dp).max())
            # ℓ1 merit f + μ‖c‖₁, μ above the multipliers: backtrack until it decreases enough.
            mu = max(mu, 1.5 * max(np.abs(yd).max(), np.abs(yp).max()) + 1.0)
            merit = x.cost + mu * x.infeas
            g_slack = lam2 * (np.minimum(x.d - lb, 0.0) + np.maximum(x.d - ub, 0.0))
            slope = min(x.g_u @ du + (x.g_d + g_slack) @ dd - mu * x.infeas, 0.0)
            # A step at the round-off level of the merit is taken as it is.
            floor = 1e-12 * (abs(merit) + 1.0)
            t = 1.0
            for _ in range(_LINE_SEARCH):
                trial = self._point(call, np.clip(x.u + t * du, b.u_lo, b.u_hi),
                                    np.clip(x.d + t * dd, b.d_lo, b.d_hi),
                                    np.clip(x.phi + t * dp, -b.phi_max, b.phi_max))
                if trial.cost + mu * trial.infeas <= merit + _ARMIJO * t * slope + floor or step <= c.step_tol:
                    break
                t *= 0.5
            x = trial
            settled = np.array_equal(new, act)
            act = new
            if settled and x.infeas <= _MODEL_TOL and self._kkt_residual(x, b, yd, yp) <= c.kkt_tol:
                return _Run(x, True, iterations, "converged")
        return _Run(x, False, iterations, why)

    def _kkt_residual(self, x: _Point, b: _Boxes, yd: Array, yp: Array) -> float:
        """Stationarity of the NLP's Lagrangian at x with the model-row multipliers y of the last
        QP, relative to max(1, ‖∇f‖∞): |∇_x L| for a free variable; for one at its box (the line
        search clips there) only the part of ∇_x L that would push it back inside."""
        lam2 = 2.0 * self.config.lambda_alpha
        j_du, j_pu, j_pp = self._jacobian(x)
        g_d = x.g_d + lam2 * (np.minimum(x.d - b.lb, 0.0) + np.maximum(x.d - b.ub, 0.0))
        yd1, yp1 = np.r_[yd[1:], 0.0], np.r_[yp[1:], 0.0]
        j_du1, j_pp1 = np.r_[j_du[1:], 0.0], np.r_[j_pp[1:], 0.0]
        r_u = x.g_u + j_du * yd + j_pu * yp
        r_d = g_d + yd - yd1
        r_p = yp + j_du1 * yd1 + j_pp1 * yp1
        worst = 0.0
        for value, lo, hi, r in ((x.u, b.u_lo, b.u_hi, r_u), (x.d, b.d_lo, b.d_hi, r_d),
                                 (x.phi, -b.phi_max, b.phi_max, r_p)):
            # At a lower bound the Lagrangian gradient may point up (r ≥ 0), at an upper one down.
            r = np.where(value <= lo + _SET_TOL, np.minimum(r, 0.0), np.where(value >= hi - _SET_TOL, np.maximum(r, 0.0), r))
            worst = max(worst, float(np.abs(r).max()))
        scale = max(1.0, float(np.abs(x.g_u).max()), float(np.abs(g_d).max()))
        return worst / scale

    def _jacobian(self, x: _Point) -> tuple[Array, Array, Array]:
        """∂c_d/∂u_k (= ∂c_d/∂φ_k), ∂c_φ/∂u_k and ∂c_φ/∂φ_k of the model rows at x."""
        ds, a = self.ds, self.ds / self.ego.lr
        sec2 = 1.0 + x.tan_h * x.tan_h
        return -ds * sec2, -a * np.cos(x.phi_from) * sec2, -1.0 - a * x.sin_u * x.tan_h * x.sec_h

    def _side_starts(self, call: _Call, b: _Boxes, u: Array, d: Array, phi: Array) -> list[tuple[Array, Array, Array]]:
        """Starts (u, d, φ): the guess when no risk row weighs on it, else for each of the
        `_HOMOTOPIES` rows that cost it most the guess pushed at least `_SIDE_GAP` [m] above and
        below that row where it is closer (ramped in and out over `_SIDE_RAMP` knots, kept in the
        corridor), once per distinct start."""
        if not len(call.risk_d):
            return [(u, d, phi)]
        gap = d - call.risk_d  # d − d̂
        weight = (call.risk_w / (gap * gap + self.config.dyn_eps)).sum(axis=1)
        knots = np.arange(self._nk)
        starts: list[tuple[Array, Array, Array]] = []
        for i in np.argsort(-weight, kind="stable")[:_HOMOTOPIES]:
            on = np.flatnonzero(call.risk_w[i] > 0)
            if weight[i] <= 0.0 or not len(on):
                continue
            for side in (1.0, -1.0):
                push = np.maximum(_SIDE_GAP - side * gap[i, on], 0.0) * side
                if not push.any():
                    start = (u, d, phi)
                else:
                    offset = np.interp(knots, np.r_[on[0] - _SIDE_RAMP, on, on[-1] + _SIDE_RAMP], np.r_[0.0, push, 0.0])
                    pushed = np.clip(d + offset, b.lb, b.ub)
                    start = (np.zeros(self._nk), pushed, np.arctan(np.diff(np.r_[call.d0, pushed]) / self.ds))
                if not any(np.array_equal(start[1], other[1]) for other in starts):
                    starts.append(start)
        return starts or [(u, d, phi)]


@dataclass(frozen=True)
class _Run:
    """The end of one SQP run from one start."""

    x: _Point
    converged: bool
    iterations: int
    why: str

