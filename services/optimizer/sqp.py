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
    Budget,
    FrenetSolution,
    NlpData,
    PathProblem,
    fallback_solution,
    guarded_solve,
    rollout,
    tracked,
)

# -- banded Newton-SQP ------------------------------------------------------------------------
# KKT unknowns per stage k: u_k, y_d,k, y_φ,k, z_{k+1}, d_{k+1}, φ_{k+1} (y = multipliers of the two
# model rows, z of the curvature row of knot k + 1); in this order every row couples only unknowns at
# most 4 places away.
_STAGE = 6
_HALF_BAND = 4
_QP_PASSES = 12  # active-set passes per QP; one banded solve each
_LINE_SEARCH = 12  # halvings of the step before it is taken as it is
_ARMIJO = 1e-4
_SET_TOL = 1e-10  # [m, rad] a bound counts as crossed beyond this
_MODEL_TOL = 1e-8  # [m, rad] ‖c‖₁ of the model rows and of the curvature rows' excess at a converged point
# The curvature rows are exact penalties of weight 1/(2·give), give = _ROW_GIVE·Δs² [rad·m per unit of multiplier]
# to start with (soft: a stiff one makes the active set of the boxes on u thrash), tightened by _ROW_TIGHTEN (with
# inputs at their boxes _ROW_TIGHTEN_BOXED) while a
# converged point leaves a row by more than a tenth of the room κ_max − κ_lim, down to _ROW_GIVE_MIN·Δs².
# A row left at a converged point is one the corridor's slack (λ_α) pulls against: its excess shrinks far more slowly
# than the give (×0.27 for ×10⁻³ in a SLACKED cycle of stalled_centre), so a tightening is a large one, 10⁻⁶: one
# re-convergence of 2–3 iterations where steps of 10⁻³ took two (10–13 iterations a cycle); with inputs at their
# boxes a step of 10⁻³ already makes their active set thrash (test_curvature_limit_active_same_path)
_ROW_GIVE = 1e-3
_ROW_TIGHTEN = 1e-6
_ROW_TIGHTEN_BOXED = 1e-2
_ROW_GIVE_MIN = 1e-11
_STALL, _STALL_GAIN = 1000000, 1e-5  # a run whose merit fell by less than this share over that many iterations has stalled
_HESSIAN_FLOOR = 1e-3  # the QP Hessian's (u_k, φ_k) blocks keep their eigenvalues at least this share of h_u
_CURVATURE_FLOOR = 0.1  # the risk terms may lower the QP Hessian in d to this share of its convex part
_RISK_STEP = 2.0  # [Δs] the risk terms' Newton step in d per iteration at most about this
_HOMOTOPIES = 2  # risk rows passed on each side by a start of their own
_EXACT_FIRST = True
_FIRST_RUN = 12  # iterations of the first run, with risk rows, before the other sides are tried
_SIDE_GAP = 0.55  # [ego widths] a path within this of a risk row is tried from its other side (1 m for a 1.8 m car)
_SIDE_RAMP = 10  # knots over which such a start leaves and rejoins the guess

# active-set rows (per stage: −1 at the lower bound, 0 free, +1 at the upper one)
_U, _PHI, _PEN, _CURV = range(4)


@dataclass(frozen=True)
class _Boxes:
    """Bounds of the α-free NLP: u_lo ≤ u ≤ u_hi [rad], |φ| ≤ φ_max [rad], the corridor lb ≤ d ≤ ub [m]
    beyond which the slack piece is paid (∓inf past the stop), and per stage k the curvature rows of knot k+1,
    (problem.py): `curv_psi` ψ̄m [rad] (0 in the last stage, which has none), `kappa` κ_lim [1/m]."""

    u_lo: Array
    u_hi: Array
    phi_max: float
    lb: Array
    ub: Array
    curv_psi: Array
    kappa: float
    curv_tol: float  # [rad·m] the curvature rows' excess a converged point may keep (`_ROW_GIVE`)


@dataclass(frozen=True)
class _Point:
    """An SQP iterate (u, d, φ over the stages) with its model rows c_d, c_φ and cost f.

    `g_*`/`h_*` are the gradient and Hessian diagonal of f without the slack term, which the
    QP adds exactly (piecewise) where it is active; `curv_g` the curvature rows per stage (the upper one,
    turn − reach ≤ 0, and the lower one, turn + reach ≥ 0, `_curvature`; −inf and +inf in the last stage) and `curv_j`
    their derivatives (side, [∂/∂h_{k+1}, ∂/∂h_k, ∂/∂d_{k+1}], stage); `penalty` the curvature rows' exact
    penalty on their excess (`_ROW_GIVE`; `cost` is f alone), `bend` the rows' largest excess [rad·m]; `infeas` is
    ‖c‖₁ of the model rows plus the excess over the φ boxes; `phi_from`, `tan_h`, `sec_h` (φ_k, tan and sec of φ_k + u_k) give the Jacobian.
    """

    u: Array
    d: Array
    phi: Array
    c_d: Array
    c_p: Array
    curv_g: Array
    curv_j: Array
    phi_from: Array
    tan_h: Array
    sec_h: Array
    sin_u: Array
    cost: float
    penalty: float
    bend: float
    g_u: Array
    h_u: Array
    g_d: Array
    h_d: Array
    h_d_near: Array
    h_d_exact: Array
    infeas: float


@dataclass(frozen=True)
class _Call:
    """One problem's numbers on the stages k = 1..n−1, as the SQP iterations use them."""

    d0: float
    phi0: float
    centre: Array
    prev_d: Array
    w_open: Array  # 1 before the first blocked knot, 0 past it: the state costs' weight [-]
    w_cons: Array  # λ_consistency where the previous path covers an open knot [1/m²]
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


def _row_rule(upper: Array, lower: Array, current: ActiveSet) -> ActiveSet:
    """The curvature rows' penalty pieces, modelled where a row's linearised value after the step is past its
    bound (`upper` > 0, `lower` < 0; held a hair inside), as the slack pieces are."""
    up = (upper > np.where(current > 0, -_SET_TOL, _SET_TOL)).view(np.int8)
    return up - (lower < np.where(current < 0, _SET_TOL, -_SET_TOL)).view(np.int8)


def _convex(lu: Array, piv: NDArray[np.int32], rows: int) -> bool:
    """Whether a factorised KKT matrix has the determinant sign of a convex QP's: (−1)^(model rows + active
    curvature rows), the fixed and free rows adding nothing. An odd number of negative directions of the reduced
    Hessian flips it (one at a saddle of a risk row's crest)."""
    n = lu.shape[1]
    diagonal = lu[2 * _HALF_BAND]  # U's diagonal in gbtrf's band storage
    negative = int(np.count_nonzero(diagonal < 0.0)) + int(np.count_nonzero(piv != np.arange(n)))  # scipy: 0-based
    return (negative - (2 * (n // _STAGE) + rows)) % 2 == 0


def _slack_rule(value: Array, lb: Array, ub: Array, current: ActiveSet) -> ActiveSet:
    """The slack piece is modelled where d is past the corridor bound (held a hair inside it)."""
    hi = (value > ub + np.where(current > 0, -_SET_TOL, _SET_TOL)).view(np.int8)
    return hi - (value < lb - np.where(current < 0, -_SET_TOL, _SET_TOL)).view(np.int8)


def _shift_down(a: Array) -> Array:
    """a[k − 1] at k, 0 at k = 0."""
    out = np.empty_like(a)
    out[0] = 0.0
    out[1:] = a[:-1]
    return out


def _shift_up(a: Array) -> Array:
    """a[k + 1] at k, 0 at the end."""
    out = np.empty_like(a)
    out[-1] = 0.0
    out[:-1] = a[1:]
    return out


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
        nk = n - 1
        self._nk = nk
        self._size = _STAGE * nk
        k = np.arange(nk)
        iu, iyd, iyp, iz, i_d, ip = (_STAGE * k + j for j in range(_STAGE))
        ip_prev, id_prev = ip[:-1], i_d[:-1]  # φ_k, d_k of stage k ≥ 1
        iyd1, iyp1 = iyd[1:], iyp[1:]
        # KKT entries, each group's values set by `_qp`: the diagonal of H and of the z rows, the model rows' J
        # (and Jᵀ), the curvature rows' entries C (rows z: +u_{k+1}, +φ_{k+1}, −u_k, −φ_k, ±a·d_{k+1}) and Cᵀ.
        diag = [(iu, iu), (ip, ip), (i_d, i_d), (iz, iz), (iu[1:], ip[:-1]), (ip[:-1], iu[1:])]
        jac = [(iyd, iu), (iyd1, id_prev), (iyd1, ip_prev), (iyd, i_d), (iyp, iu), (iyp1, ip_prev), (iyp, ip)]
        curv = [(iz[:-1], iu[1:]), (iz[:-1], ip[:-1]), (iz[:-1], iu[:-1]), (iz[1:-1], ip[:-2]), (iz[:-1], i_d[:-1])]
        groups = diag + jac + [(c, r) for r, c in jac] + curv + [(c, r) for r, c in curv]
        rows = np.concatenate([r for r, _ in groups])
        cols = np.concatenate([c for _, c in groups])
        sizes = [len(r) for r, _ in groups]
        bounds = np.cumsum([0] + sizes)
        self._group = {name: slice(bounds[i], bounds[i + 1]) for i, name in enumerate(
            ["h_u", "h_p", "h_d", "zz", "h_up", "h_pu"] + [f"j{i}" for i in range(7)] + [f"tj{i}" for i in range(7)]
            + [f"c{i}" for i in range(5)] + [f"ct{i}" for i in range(5)])}
        b = _HALF_BAND
        self._band_shape = (3 * b + 1, self._size)
        flat = (2 * b + rows - cols) * self._size + cols  # gbsv band storage, ldab = 3b + 1
        self._at = {name: flat[part] for name, part in self._group.items()}  # each group's entries in the band
        # The entries of each u_k's and φ_{k+1}'s stationarity row, zeroed when it is fixed at a box; padded with
        # entry 0, which lies in the factorisation's workspace (gbsv's first rows need not be set)
        self._row_u = self._row_entries(flat, rows, iu)
        self._row_p = self._row_entries(flat, rows, ip)
        self._gbtrf, self._gbtrs = get_lapack_funcs(("gbtrf", "gbtrs"), (np.empty(1),))

    @staticmethod
    def _row_entries(flat: NDArray[np.intp], rows: NDArray[np.intp], of: NDArray[np.intp]) -> NDArray[np.intp]:
        """Per unknown in `of`, the band positions of every entry in its row, padded with 0: (len(of), most)."""
        members = [flat[rows == r] for r in of]
        out = np.zeros((len(of), max(len(m) for m in members)), dtype=np.intp)
        for i, m in enumerate(members):
            out[i, : len(m)] = m
        return out

    # -- the NLP's pieces, vectorised over the stages -----------------------------------------
    def _point(self, data: _Call, b: _Boxes, u: Array, d: Array, phi: Array, give: float) -> _Point:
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
        curv_g, curv_j = self._curvature(b, h, d, tan_h, sec_h)
        over = np.maximum(curv_g[0], 0.0) + np.maximum(-curv_g[1], 0.0)
        penalty = float(over @ over) / (2.0 * give)
        tan_u = np.tan(u)
        tan2_u = tan_u * tan_u
        cost = c.q_u * (u @ u) + c.lambda_curve * tan2_u.sum()
        g_u = 2.0 * c.q_u * u + (2.0 * c.lambda_curve) * tan_u * (1.0 + tan2_u)
        h_u = 2.0 * c.q_u + (2.0 * c.lambda_curve) * (1.0 + tan2_u) * (1.0 + 3.0 * tan2_u)
        w_open, w_cons = data.w_open, data.w_cons
        off_c, off_p = d - data.centre, d - data.prev_d
        alpha = np.maximum(np.maximum(data.lb - d, d - data.ub), 0.0)
        cost += c.q_d * (w_open @ (d * d)) + c.lambda_risk * (w_open @ (off_c * off_c)) + w_cons @ (off_p * off_p)
        cost += c.lambda_alpha * (alpha @ alpha)
        g_d = 2.0 * (w_open * (c.q_d * d + c.lambda_risk * off_c) + w_cons * off_p)
        h_d = data.h_d_base
        if len(data.risk_d):
            gap = data.risk_d - d
            q = gap * gap + c.dyn_eps
            wq = data.risk_w / q
            cost += c.lambda_dyn * float(wq.sum())
            wq_q = wq / q
            g_d = g_d + (2.0 * c.lambda_dyn) * (wq_q * gap).sum(axis=0)
            curv = (wq_q * (6.0 * gap * gap - 2.0 * c.dyn_eps) / q).sum(axis=0)
            # a risk row's crest has negative curvature (`h_d_exact`): clipped there (`h_d_near`), and while the
            # steps are long (`h_d`) at least |∇f|/(_RISK_STEP·Δs), so that they stay within _RISK_STEP·Δs (the
            # clipped curvature alone sent d tens of metres; near a solution the same floor makes the steps creep)
            h_d_exact = h_d + c.lambda_dyn * curv
            crest = h_d_exact < h_d
            h_d_near = np.where(crest, np.maximum(h_d_exact, _CURVATURE_FLOOR * h_d), h_d_exact)
            h_d = np.where(crest, np.maximum(h_d_near, np.abs(g_d) / (_RISK_STEP * ds)), h_d_exact)
        else:
            h_d_near = h_d_exact = h_d
        infeas = float(np.abs(c_d).sum() + np.abs(c_p).sum() + np.maximum(np.abs(phi) - b.phi_max, 0.0).sum())
        return _Point(u, d, phi, c_d, c_p, curv_g, curv_j, phi_from, tan_h, sec_h, sin_u, float(cost), penalty,
                      float(over.max()), g_u, h_u, g_d, h_d, h_d_near, h_d_exact, infeas)

    def _curvature(self, b: _Boxes, h: Array, d: Array, tan_h: Array, sec_h: Array) -> tuple[Array, Array]:
        """The curvature rows of every stage at x, and their derivatives (`_Point.curv_g`, `curv_j`):
        turn ∓ reach with turn = ψ̄m·r + (h_{k+1} − h_k)·Δs, reach = κ_lim·r²·(sec h_k + sec h_{k+1})/2,
        r = Δs − ψ̄m·d_{k+1} (problem.py) [rad·m]."""
        nk, ds, kappa = self._nk, self.ds, b.kappa
        psi = b.curv_psi[:-1]
        arc = ds - psi * d[:-1]
        mean_sec = 0.5 * (sec_h[:-1] + sec_h[1:])
        turn = psi * arc + np.diff(h) * ds
        reach = kappa * arc * arc * mean_sec
        g = np.empty((2, nk))
        g[0, :-1], g[1, :-1] = turn - reach, turn + reach
        g[0, -1], g[1, -1] = -np.inf, np.inf
        # ∂reach by h_{k+1}, h_k and d_{k+1}; ∂turn: Δs, −Δs and −ψ̄m²
        by_next = kappa * arc * arc * 0.5 * sec_h[1:] * tan_h[1:]
        by_prev = kappa * arc * arc * 0.5 * sec_h[:-1] * tan_h[:-1]
        by_d = -2.0 * kappa * arc * psi * mean_sec
        j = np.zeros((2, 3, nk))
        j[0, 0, :-1], j[0, 1, :-1], j[0, 2, :-1] = ds - by_next, -ds - by_prev, -psi * psi - by_d
        j[1, 0, :-1], j[1, 1, :-1], j[1, 2, :-1] = ds + by_next, -ds + by_prev, -psi * psi + by_d
        return g, j

    def _qp(self, x: _Point, b: _Boxes, act: ActiveSet, give: float, budget: Budget, bounded: bool,
            y: tuple[Array, Array] | None, h_d0: Array | None = None) -> tuple[Array, ActiveSet, bool] | None:
        """The SQP step from x: the QP solution (Δu, y_d, y_φ, z, Δd, Δφ interleaved) and its active set (rows
        u, φ, slack piece, curvature; −1/0/+1 per stage), starting from `act`; the last pass's, unsettled, once
        the `budget` is spent (`bounded`: else the passes are counted, not cut short). `y`: the model rows' multipliers of the last QP, for the curvature of
        the Lagrangian (`_hessian`); `h_d0` the cost's curvature in d to use (default `_Point.h_d`). The flag
        with the solution is whether the last pass's matrix has the inertia of a convex QP, as far as the sign of
        its determinant tells (`_convex`): with the exact curvature of a risk row's crest it may not."""
        at = self._at
        h_d0 = x.h_d if h_d0 is None else h_d0
        lam2 = 2.0 * self.config.lambda_alpha
        j_du, j_pu, j_pp = self._jacobian(x)
        h_u, h_up, h_p = self._hessian(x, y)
        up_next, up_prev, up_d = x.curv_j[0]
        # The matrix without the slack pieces, the curvature rows' own rows and the fixed rows, in gbsv band
        # storage (the curvature columns for the upper rows); each pass copies it and sets only the d diagonal,
        # the active curvature rows and the fixed rows.
        ab_base = np.zeros(self._band_shape)
        base = ab_base.reshape(-1)
        base[at["h_u"]] = h_u
        base[at["h_up"]] = h_up[1:]
        base[at["h_pu"]] = h_up[1:]
        base[at["h_p"]] = h_p
        base[at["h_d"]] = h_d0
        base[at["zz"]] = 1.0
        for name, v in (("j0", j_du), ("j1", -1.0), ("j2", j_du[1:]), ("j3", 1.0), ("j4", j_pu), ("j5", j_pp[1:]),
                        ("j6", 1.0)):
            base[at[name]] = v
            base[at["t" + name]] = v
        curv_up = (up_next[:-1], up_next[:-1], up_prev[:-1], up_prev[1:-1], up_d[:-1])
        for i, v in enumerate(curv_up):
            base[at[f"ct{i}"]] = v
        j_du1, j_pp1 = _shift_up(j_du), _shift_up(j_pp)
        rhs = np.empty(self._size)
        rhs[1::_STAGE] = -x.c_d
        rhs[2::_STAGE] = -x.c_p
        states = True  # the φ boxes (dropped for this QP once the matrix is singular)
        visited: list[ActiveSet] = []
        last = False  # the pass after a cycle was broken: its solution is the step
        sol = np.zeros(0)  # none yet
        convex = True
        for passes in range(_QP_PASSES):
            if bounded and passes and budget.exhausted():
                return sol, act, convex
            budget.spend()
            act_u, act_p, pen, act_c = act
            pen_on = pen != 0
            ab = ab_base.copy()
            flat = ab.reshape(-1)
            g_d = x.g_d
            if pen_on.any():
                flat[at["h_d"]] = h_d0 + lam2 * pen_on
                g_d = g_d + lam2 * np.where(pen < 0, x.d - b.lb, np.where(pen > 0, x.d - b.ub, 0.0))
            on = act_c != 0
            lower = act_c < 0
            j_next, j_prev, j_d = up_next, up_prev, up_d
            if on.any():
                if lower.any():
                    lo_next, lo_prev, lo_d = x.curv_j[1]
                    j_next, j_prev, j_d = (np.where(lower, lo, up) for lo, up in
                                           ((lo_next, up_next), (lo_prev, up_prev), (lo_d, up_d)))
                    for i, v in enumerate((j_next[:-1], j_next[:-1], j_prev[:-1], j_prev[1:-1], j_d[:-1])):
                        flat[at[f"ct{i}"]] = v
                mask = on.astype(float)
                m1, m3 = mask[:-1], mask[1:-1]
                for i, v in enumerate((j_next[:-1] * m1, j_next[:-1] * m1, j_prev[:-1] * m1, j_prev[1:-1] * m3,
                                       j_d[:-1] * m1)):
                    flat[at[f"c{i}"]] = v
                # a curvature row's penalty piece: z = (its value)/give; a row over-determined by the boxes of its
                # inputs shows as a large multiplier, which releases them
                flat[at["zz"]] = np.where(on, -give, 1.0)
                rhs[3::_STAGE] = np.where(act_c > 0, -x.curv_g[0], np.where(lower, -x.curv_g[1], 0.0))
            else:
                rhs[3::_STAGE] = 0.0
            fixed_u, fixed_p = act_u != 0, act_p != 0
            if fixed_u.any():
                flat[self._row_u[fixed_u]] = 0.0
                flat[at["h_u"][fixed_u]] = 1.0
                rhs[0::_STAGE] = np.where(act_u < 0, b.u_lo - x.u, np.where(act_u > 0, b.u_hi - x.u, -x.g_u))
            else:
                rhs[0::_STAGE] = -x.g_u
            if fixed_p.any():
                flat[self._row_p[fixed_p]] = 0.0
                flat[at["h_p"][fixed_p]] = 1.0
                rhs[5::_STAGE] = np.where(act_p < 0, -b.phi_max - x.phi, np.where(act_p > 0, b.phi_max - x.phi, 0.0))
            else:
                rhs[5::_STAGE] = 0.0
            rhs[4::_STAGE] = -g_d
            flat[0] = 0.0  # the rows fixed above point their unused entries here, in the factorisation's workspace
            lu, piv, info = self._gbtrf(ab, _HALF_BAND, _HALF_BAND, overwrite_ab=1)
            if info == 0:
                sol, info = self._gbtrs(lu, _HALF_BAND, _HALF_BAND, rhs, piv)
                convex = _convex(lu, piv, int(np.count_nonzero(on)))
            if info != 0 or not len(sol) or not np.isfinite(sol).all():
                if not states or not act_p.any():
                    return None
                # Boxes on a state and on the inputs that drive it can over-determine the model rows; drop the
                # φ boxes for this QP (the line search clips them).
                states = False
                act = act.copy()
                act[_PHI] = 0
                continue
            du, yd, yp, zz, dd, dp = (sol[j::_STAGE] for j in range(_STAGE))
            new = np.zeros_like(act)
            # The boxes rarely hold: skip the rule where none does and the step stays inside.
            u_new, d_new, p_new = x.u + du, x.d + dd, x.phi + dp
            pulled = on.any()  # the curvature rows' multipliers in u_k's and φ_{k+1}'s gradient
            if act_u.any() or not ((u_new >= b.u_lo).all() and (u_new <= b.u_hi).all()):
                force = h_u * du + h_up * _shift_down(dp) + x.g_u + j_du * yd + j_pu * yp
                if pulled:
                    force += j_prev * zz + _shift_down(j_next * zz)
                new[_U] = _box_rule(u_new, b.u_lo, b.u_hi, act_u, force)
            if states and (act_p.any() or np.abs(p_new).max() > b.phi_max):
                force = h_p * dp + _shift_up(h_up * du) + yp + j_du1 * _shift_up(yd) + j_pp1 * _shift_up(yp)
                if pulled:
                    force += j_next * zz + _shift_up(j_prev * zz)
                new[_PHI] = _box_rule(p_new, -b.phi_max, b.phi_max, act_p, force)
            new[_PEN] = _slack_rule(d_new, b.lb, b.ub, pen)
            dh = du + _shift_down(dp)  # Δh_k = Δu_k + Δφ_k
            dh_next = _shift_up(dh)
            new[_CURV] = _row_rule(x.curv_g[0] + up_next * dh_next + up_prev * dh + up_d * dd,
                                   x.curv_g[1] + x.curv_j[1, 0] * dh_next + x.curv_j[1, 1] * dh + x.curv_j[1, 2] * dd,
                                   act_c)
            if np.array_equal(new, act):
                return sol, act, convex
            if any(np.array_equal(new, seen) for seen in visited):
                # a cycle (pieces at their kinks flipping in turn): model every piece and box any set of the cycle
                # had, the latest sign first — a convex majorant of the pieces near x — and solve once more
                cycle = visited[next(i for i, seen in enumerate(visited) if np.array_equal(new, seen)):] + [act]
                union = new.copy()
                for seen in reversed(cycle):
                    union = np.where(union != 0, union, seen)
                if np.array_equal(union, act):
                    return sol, act, convex
                new, last = union, True
            elif last:
                return sol, act, convex
            visited.append(act)
            act = new
        return sol, act, convex

    def solve(self, problem: PathProblem) -> FrenetSolution:
        return guarded_solve(self, problem, self._solve)

    def _solve(self, problem: PathProblem, data: NlpData) -> FrenetSolution:
        c = self.config
        t0 = time.perf_counter()
        budget = Budget.for_call(c) if problem.budget is None else problem.budget
        lb, ub = data.d_lb[1:], data.d_ub[1:]
        room = max(self.ego.max_curvature - data.curv_kappa, 0.0)  # κ_max − κ_lim [1/m]
        b = _Boxes(data.u_lo, data.u_hi, c.phi_max, lb, ub, np.r_[data.curv_psi, 0.0], data.curv_kappa,
                   0.1 * room * self.ds**2)
        w_open = data.w_open[1:]
        w_cons = c.lambda_consistency * data.prev_w[1:]
        call = _Call(
            data.d0, data.phi0, data.centre[1:], data.prev_d[1:], w_open, w_cons, lb, ub,
            data.risk_d[: data.n_risk, 1:], data.risk_w[: data.n_risk, 1:],
            2.0 * (w_open * (c.q_d + c.lambda_risk) + w_cons),
        )
        # The risk terms make the NLP non-convex: each risk row can be passed on either side, and the start decides
        # which minimum the iterations reach. So once the guess has converged, a path that passes a risk row that
        # weighs on it within _SIDE_GAP ego widths is tried from the other side too (the guess pushed past that row), and the
        # cheapest converged minimum is kept; the budget bounds all runs together.
        # A first run that has not converged within _FIRST_RUN iterations is on a crest more often than not (it
        # creeps over it): the other sides are tried first, then it goes on from where it is.
        cap = min(c.max_iter, c.sqp_max_iter)
        risky = len(call.risk_d) > 0
        best = self._iterate(call, b, data, data.guess_u, data.guess_d[1:], data.guess_phi[1:], budget,
                             min(cap, _FIRST_RUN) if risky else cap)
        iterations = best.iterations
        starts = self._other_sides(call, b, data, best.x) if risky else []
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

    def _iterate(self, call: _Call, b: _Boxes, data: NlpData, u0: Array, d0: Array, phi0: Array, budget: Budget,
                 max_iter: int) -> _Run:
        """SQP iterations from (u0, d0, φ0) until the KKT residual is below `kkt_tol` with the curvature rows
        held (`_ROW_GIVE`), `max_iter` iterations, or the `budget` is spent (at least one iteration whole, checked
        between the QP's passes and the line search's trial points too)."""
        c, nk, ds2 = self.config, self._nk, self.ds * self.ds
        lb, ub = b.lb, b.ub
        give = _ROW_GIVE * ds2
        x = self._point(call, b, np.clip(u0, b.u_lo, b.u_hi), d0, np.clip(phi0, -b.phi_max, b.phi_max), give)
        act = np.zeros((4, nk), dtype=np.int8)
        act[_PEN] = _slack_rule(x.d, lb, ub, act[_PEN])
        mu = 1.0
        multipliers: tuple[Array, Array] | None = None
        merits: list[float] = []
        steps: list[float] = []
        near = False  # the last step moved d less than half of _RISK_STEP·Δs
        iterations, why = 0, "no convergence"
        for iterations in range(1, max_iter + 1):
            if iterations > 1 and budget.exhausted():
                return _Run(x, False, iterations - 1, budget.why())
            taken = None
            exact_first = _EXACT_FIRST and near and bool(np.any(x.h_d_exact < x.h_d_near))
            for h_d0 in ((x.h_d_exact, x.h_d_near) if exact_first else (x.h_d_near if near else x.h_d,)):
                # near a solution on a risk row's crest the exact curvature first (a Newton step, where the clipped
                # one only creeps), kept only if the merit takes it whole (a step towards a saddle it does not)
                qp = self._qp(x, b, act, give, budget, iterations > 1, multipliers, h_d0)
                if qp is None or (h_d0 is x.h_d_exact and not qp[2]):
                    continue  # a step towards a saddle: the clipped curvature's instead
                sol, new, _ = qp
                trial, t, mu = self._line_search(call, b, x, sol, give, mu, budget, iterations > 1)
                taken = (sol, new, trial)
                if t == 1.0:
                    break
            if taken is None:
                why = "singular KKT matrix"
                break
            if iterations > 1 and budget.exhausted():
                return _Run(x, False, iterations - 1, budget.why())
            sol, new, trial = taken
            du, yd, yp, zz, dd, dp = (sol[j::_STAGE] for j in range(_STAGE))
            multipliers = (yd.copy(), yp.copy())
            near = bool(np.abs(dd).max() < 0.5 * _RISK_STEP * self.ds)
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
            if settled and x.infeas <= _MODEL_TOL and self._kkt_residual(x, b, yd, yp, zz, act) <= c.kkt_tol:
                if x.bend <= b.curv_tol or give <= _ROW_GIVE_MIN * ds2:
                    return _Run(x, True, iterations, "converged")
                # a row still left by more than its tolerance: a stiffer penalty, from here (in smaller steps where
                # inputs sit at their boxes: there a much stiffer one makes the active set thrash)
                give *= _ROW_TIGHTEN_BOXED if act[_U].any() else _ROW_TIGHTEN
                x = self._point(call, b, x.u, x.d, x.phi, give)
                merits.clear()  # another merit function
                steps.clear()
        return _Run(x, False, iterations, why)

    def _line_search(self, call: _Call, b: _Boxes, x: _Point, sol: Array, give: float, mu: float, budget: Budget,
                     bounded: bool) -> tuple[_Point, float, float]:
        """The point along the QP step `sol` from x that the ℓ1 merit f + penalty + μ‖c‖₁ accepts (μ above the
        multipliers; backtracking until it decreases enough), its step length and μ. A trial point is the inputs
        u + t·Δu driven through the model (`problem.rollout`), not x + t·Δ: it satisfies the model rows, so the
        merit never refuses a good step for their second-order error — with the multipliers of an elastic
        corridor's slack (10⁶ and more) it refused every step longer than a few percent (the Maratos effect).
        Each trial point is a unit of the `budget`; once it is spent (`bounded`) the last one is taken as it is."""
        c = self.config
        lam2 = 2.0 * c.lambda_alpha
        du, yd, yp, _, dd, dp = (sol[j::_STAGE] for j in range(_STAGE))
        step = max(np.abs(du).max(), np.abs(dd).max(), np.abs(dp).max())
        mu = max(mu, 1.5 * max(np.abs(yd).max(), np.abs(yp).max()) + 1.0)
        merit = x.cost + x.penalty + mu * x.infeas
        g_slack = lam2 * (np.minimum(x.d - b.lb, 0.0) + np.maximum(x.d - b.ub, 0.0))
        slope = min(float(x.g_u @ du + (x.g_d + g_slack) @ dd) + self._penalty_slope(x, du, dd, dp, give)
                    - mu * x.infeas, 0.0)
        floor = 1e-12 * (abs(merit) + 1.0)  # a step at the round-off level of the merit is taken as it is
        t = 1.0
        for tries in range(_LINE_SEARCH):
            if bounded and tries and budget.exhausted():
                break
            budget.spend()
            u = np.clip(x.u + t * du, b.u_lo, b.u_hi)
            d, phi = rollout(call.d0, call.phi0, u, self.ds, self.ego.lr)
            trial = self._point(call, b, u, d[1:], phi[1:], give)
            if trial.cost + trial.penalty + mu * trial.infeas <= merit + _ARMIJO * t * slope + floor \
                    or step <= c.step_tol:
                return trial, t, mu
            t *= 0.5
        return trial, 0.0, mu

    def _penalty_slope(self, x: _Point, du: Array, dd: Array, dp: Array, give: float) -> float:
        """The curvature penalty's derivative along the step (Δu, Δd, Δφ)."""
        dh = du + _shift_down(dp)
        slope = 0.0
        for i, excess in ((0, np.maximum(x.curv_g[0], 0.0)), (1, np.minimum(x.curv_g[1], 0.0))):
            j = x.curv_j[i]
            slope += float(excess @ (j[0] * _shift_up(dh) + j[1] * dh + j[2] * dd))
        return slope / give

    def _kkt_residual(self, x: _Point, b: _Boxes, yd: Array, yp: Array, zz: Array, act: ActiveSet) -> float:
        """Stationarity of the NLP's Lagrangian at x with the model-row multipliers y and the curvature rows'
        z of the last QP, relative to max(1, ‖∇f‖∞): |∇_x L| for a free variable; for one at its box (the line
        search clips there) only the part of ∇_x L that would push it back inside."""
        lam2 = 2.0 * self.config.lambda_alpha
        j_du, j_pu, j_pp = self._jacobian(x)
        g_d = x.g_d + lam2 * (np.minimum(x.d - b.lb, 0.0) + np.maximum(x.d - b.ub, 0.0))
        yd1, yp1 = _shift_up(yd), _shift_up(yp)
        j_du1, j_pp1 = _shift_up(j_du), _shift_up(j_pp)
        side = (act[_CURV] < 0).view(np.int8)
        j_next, j_prev, j_d = (x.curv_j[side, i, np.arange(self._nk)] for i in range(3))
        r_u = x.g_u + j_du * yd + j_pu * yp + j_prev * zz + _shift_down(j_next * zz)
        r_d = g_d + yd - yd1 + j_d * zz
        r_p = yp + j_du1 * yd1 + j_pp1 * yp1 + j_next * zz + _shift_up(j_prev * zz)
        worst = 0.0
        inf = np.inf
        for value, lo, hi, r in ((x.u, b.u_lo, b.u_hi, r_u), (x.d, -inf, inf, r_d),
                                 (x.phi, -b.phi_max, b.phi_max, r_p)):
            # At a lower bound the Lagrangian gradient may point up (r ≥ 0), at an upper one down.
            r = np.where(value <= lo + _SET_TOL, np.minimum(r, 0.0), np.where(value >= hi - _SET_TOL, np.maximum(r, 0.0), r))
            worst = max(worst, float(np.abs(r).max()))
        scale = max(1.0, float(np.abs(x.g_u).max()), float(np.abs(g_d).max()))
        return worst / scale

    def _hessian(self, x: _Point, y: tuple[Array, Array] | None) -> tuple[Array, Array, Array]:
        """The QP Hessian's (u_k, φ_k) blocks: the cost's h_u plus the model rows' curvature times their
        multipliers y of the last QP (none: Gauss-Newton), each 2×2 block's eigenvalues held at least
        _HESSIAN_FLOOR·h_u so that the QP stays convex. Returns the u diagonal, the u_k–φ_k entries (0 at k = 0,
        φ_0 being fixed) and the φ diagonal per stage (of φ_{k+1}, from the next block; 0 in the last)."""
        nk = self._nk
        if y is None:
            return x.h_u, np.zeros(nk), np.zeros(nk)
        yd, yp = y
        ds, a = self.ds, self.ds / self.ego.lr
        t, sec = x.tan_h, x.sec_h
        sec2 = sec * sec
        cos_p, sin_p = np.cos(x.phi_from), np.sin(x.phi_from)
        # c_d = … − Δs·tan h, c_φ = … − a·sin u·sec h (h = φ + u): their second derivatives in (u, φ)
        cd = -2.0 * ds * t * sec2
        f_uu = 2.0 * cos_p * sec2 * t
        f_up = -sin_p * sec2 + 2.0 * cos_p * sec2 * t
        f_pp = x.sin_u * sec * (1.0 + 2.0 * t * t)
        p = x.h_u + yd * cd - a * yp * f_uu
        q = yd * cd - a * yp * f_up
        r = yd * cd - a * yp * f_pp
        q[0], r[0] = 0.0, 0.0  # φ_0 is the ego's
        # the eigenvalues of [[p, q], [q, r]], held at the floor
        theta = 0.5 * np.arctan2(2.0 * q, p - r)
        c, s = np.cos(theta), np.sin(theta)
        lam1 = p * c * c + 2.0 * q * c * s + r * s * s
        lam2 = p * s * s - 2.0 * q * c * s + r * c * c
        floor = _HESSIAN_FLOOR * x.h_u
        lam1, lam2 = np.maximum(lam1, floor), np.maximum(lam2, floor)
        lam2[0] = 0.0  # the block at k = 0 is u_0's alone
        h_u = lam1 * c * c + lam2 * s * s
        h_up = (lam1 - lam2) * c * s
        h_pp = lam1 * s * s + lam2 * c * c
        h_u[0] = max(float(p[0]), float(floor[0]))
        h_up[0] = 0.0
        return h_u, h_up, _shift_up(h_pp)

    def _jacobian(self, x: _Point) -> tuple[Array, Array, Array]:
        """∂c_d/∂u_k (= ∂c_d/∂φ_k), ∂c_φ/∂u_k and ∂c_φ/∂φ_k of the model rows at x."""
        ds, a = self.ds, self.ds / self.ego.lr
        sec2 = 1.0 + x.tan_h * x.tan_h
        return -ds * sec2, -a * np.cos(x.phi_from) * sec2, -1.0 - a * x.sin_u * x.tan_h * x.sec_h

    def _other_sides(self, call: _Call, b: _Boxes, data: NlpData, x: _Point) -> list[tuple[Array, Array, Array]]:
        """Starts (u, d, φ) from the other side of each of the `_HOMOTOPIES` risk rows that cost the path x most
        and that it passes within `_SIDE_GAP` ego widths somewhere (from both sides of one it runs along): x's d
        pushed at least that far past the row where it is closer — and, where x runs on the row's crest only over
        a stretch (|d − d̂| below √ε, the row's curvature negative), past it on that stretch alone: the path may
        leave the row's one side for its other halfway (ramped in and out over `_SIDE_RAMP` knots, kept in the
        corridor, tracked by the model: `problem.tracked`)."""
        gap = x.d - call.risk_d  # d − d̂
        weight = (call.risk_w / (gap * gap + self.config.dyn_eps)).sum(axis=1)
        knots = np.arange(self._nk)
        near = _SIDE_GAP * self.ego.width
        crest = float(np.sqrt(self.config.dyn_eps))
        starts: list[tuple[Array, Array, Array]] = []

        def push(on: NDArray[np.intp], gaps: Array, side: float) -> None:
            lift = np.maximum(near - side * gaps, 0.0) * side
            offset = np.interp(knots, np.r_[on[0] - _SIDE_RAMP, on, on[-1] + _SIDE_RAMP], np.r_[0.0, lift, 0.0])
            pushed = np.clip(x.d + offset, b.lb, b.ub)
            u_t, d_t, phi_t = tracked(call.d0, call.phi0, np.r_[call.d0, pushed], data, self.ego, self.config, self.ds)
            starts.append((u_t, d_t[1:], phi_t[1:]))

        for i in np.argsort(-weight, kind="stable")[:_HOMOTOPIES]:
            on = np.flatnonzero(call.risk_w[i] > 0)
            if weight[i] <= 0.0 or not len(on) or np.abs(gap[i, on]).min() >= near:
                continue
            mean = float(np.mean(gap[i, on]))
            # the side x does not pass it on; both where x runs along it (a crest: the stationary point there is a
            # saddle or worse)
            for side in (1.0, -1.0) if abs(mean) < 0.5 * near else (-1.0 if mean >= 0.0 else 1.0,):
                push(on, gap[i, on], side)
            on_crest = on[np.abs(gap[i, on]) < crest]
            if 0 < len(on_crest) < len(on):
                # the longest run of crest knots, crossed to the row's other side there
                runs = np.split(on_crest, np.flatnonzero(np.diff(on_crest) > 1) + 1)
                run = max(runs, key=len)
                push(run, gap[i, run], -1.0 if float(np.mean(gap[i, run])) >= 0.0 else 1.0)
        return starts


@dataclass(frozen=True)
class _Run:
    """The end of one SQP run from one start."""

    x: _Point
    converged: bool
    iterations: int
    why: str
