"""The PO NLP without α, over the SQP's stages k = 1..n−1 and vectorised over them: its bounds (`Boxes`), one
problem's numbers (`CallData`), and at an iterate (`Iterate`, from `StageNlp.evaluate`) its cost f with gradient
and Hessian diagonal, the model rows, the curvature rows and their derivatives; the model rows' Jacobian, the QP
Hessian's (u, φ) blocks and the KKT residual of the Lagrangian (`StageNlp`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.model import Array
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.problem import NlpData
from services.optimizer.sqp.active_set import CURVATURE_PIECE, SET_TOL, ActiveSet

HESSIAN_FLOOR = 1e-3
"""The QP Hessian's (u_k, φ_k) blocks keep their eigenvalues at least this share of h_u [-]."""
CURVATURE_FLOOR = 0.1
"""The risk terms may lower the QP Hessian in d to this share of its convex part [-]."""
RISK_STEP = 2.0
"""[Δs] the risk terms' Newton step in d per iteration at most about this."""


@dataclass(frozen=True)
class Boxes:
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
    curv_tol: float  # [rad·m] the curvature rows' excess a converged point may keep (`ROW_GIVE` in solver.py)


@dataclass(frozen=True)
class Iterate:
    """An SQP iterate (u [rad], d [m], φ [rad] over the stages) with its model rows c_d, c_φ and cost f.

    `g_*`/`h_*` are the gradient and Hessian diagonal of f without the slack term, which the QP adds exactly
    (piecewise) where it is active; `curv_g` the curvature rows per stage (the upper one, turn − reach ≤ 0, and the
    lower one, turn + reach ≥ 0, `StageNlp.curvature`; −inf and +inf in the last stage) and `curv_j` their
    derivatives (side, [∂/∂h_{k+1}, ∂/∂h_k, ∂/∂d_{k+1}], stage); `penalty` the curvature rows' exact penalty on
    their excess (`ROW_GIVE` in solver.py; `cost` is f alone), `bend` the rows' largest excess [rad·m]; `infeas` is
    ‖c‖₁ of the model rows plus the excess over the φ boxes; `phi_from`, `tan_h`, `sec_h` (φ_k, tan and sec of
    φ_k + u_k) give the Jacobian; `h_d_near`/`h_d_exact` the cost's curvature in d with a risk row's crest clipped
    and exact (`h_d` floored further while the steps are long).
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
class CallData:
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


def shift_down(a: Array) -> Array:
    """a[k − 1] at k, 0 at k = 0."""
    out = np.empty_like(a)
    out[0] = 0.0
    out[1:] = a[:-1]
    return out


def shift_up(a: Array) -> Array:
    """a[k + 1] at k, 0 at the end."""
    out = np.empty_like(a)
    out[-1] = 0.0
    out[:-1] = a[1:]
    return out


@dataclass(frozen=True)
class StageNlp:
    """The NLP's pieces for one solver's size: n − 1 = `nk` stages Δs = `ds` [m] apart, the `ego`'s ℓr [m] and the
    cost weights of `config`."""

    config: OptimizerConfig
    ego: Vehicle
    ds: float
    nk: int

    def boxes(self, data: NlpData) -> Boxes:
        """The bounds of one call on the stages k = 1..n−1 (`NlpData`'s entries at k = 0 are the ego's)."""
        c = self.config
        room = max(self.ego.max_curvature - data.curv_kappa, 0.0)  # κ_max − κ_lim [1/m]
        return Boxes(data.u_lo, data.u_hi, c.phi_max, data.d_lb[1:], data.d_ub[1:], np.r_[data.curv_psi, 0.0],
                     data.curv_kappa, 0.1 * room * self.ds**2)

    def call_data(self, data: NlpData) -> CallData:
        """One call's numbers on the stages k = 1..n−1, the risk rows in use only."""
        c = self.config
        w_open = data.w_open[1:]
        w_cons = c.lambda_consistency * data.prev_w[1:]
        return CallData(
            data.d0, data.phi0, data.centre[1:], data.prev_d[1:], w_open, w_cons, data.d_lb[1:], data.d_ub[1:],
            data.risk_d[: data.n_risk, 1:], data.risk_w[: data.n_risk, 1:],
            2.0 * (w_open * (c.q_d + c.lambda_risk) + w_cons),
        )

    def evaluate(self, data: CallData, b: Boxes, u: Array, d: Array, phi: Array, give: float) -> Iterate:
        """The NLP at (u, d, φ) over the stages [rad, m, rad], the curvature rows' penalty of weight 1/(2·give)."""
        ds, c, nk = self.ds, self.config, self.nk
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
        curv_g, curv_j = self.curvature(b, h, d, tan_h, sec_h)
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
            # steps are long (`h_d`) at least |∇f|/(RISK_STEP·Δs), so that they stay within RISK_STEP·Δs (the
            # clipped curvature alone sent d tens of metres; near a solution the same floor makes the steps creep)
            h_d_exact = h_d + c.lambda_dyn * curv
            crest = h_d_exact < h_d
            h_d_near = np.where(crest, np.maximum(h_d_exact, CURVATURE_FLOOR * h_d), h_d_exact)
            h_d = np.where(crest, np.maximum(h_d_near, np.abs(g_d) / (RISK_STEP * ds)), h_d_exact)
        else:
            h_d_near = h_d_exact = h_d
        infeas = float(np.abs(c_d).sum() + np.abs(c_p).sum() + np.maximum(np.abs(phi) - b.phi_max, 0.0).sum())
        return Iterate(u, d, phi, c_d, c_p, curv_g, curv_j, phi_from, tan_h, sec_h, sin_u, float(cost), penalty,
                      float(over.max()), g_u, h_u, g_d, h_d, h_d_near, h_d_exact, infeas)

    def curvature(self, b: Boxes, h: Array, d: Array, tan_h: Array, sec_h: Array) -> tuple[Array, Array]:
        """The curvature rows of every stage at x, and their derivatives (`Iterate.curv_g`, `curv_j`):
        turn ∓ reach with turn = ψ̄m·r + (h_{k+1} − h_k)·Δs, reach = κ_lim·r²·(sec h_k + sec h_{k+1})/2,
        r = Δs − ψ̄m·d_{k+1} (problem.py) [rad·m]."""
        nk, ds, kappa = self.nk, self.ds, b.kappa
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

    def kkt_residual(self, x: Iterate, b: Boxes, yd: Array, yp: Array, zz: Array, act: ActiveSet) -> float:
        """Stationarity of the NLP's Lagrangian at x with the model-row multipliers y and the curvature rows'
        z of the last QP, relative to max(1, ‖∇f‖∞): |∇_x L| for a free variable; for one at its box (the line
        search clips there) only the part of ∇_x L that would push it back inside."""
        lam2 = 2.0 * self.config.lambda_alpha
        j_du, j_pu, j_pp = self.jacobian(x)
        g_d = x.g_d + lam2 * (np.minimum(x.d - b.lb, 0.0) + np.maximum(x.d - b.ub, 0.0))
        yd1, yp1 = shift_up(yd), shift_up(yp)
        j_du1, j_pp1 = shift_up(j_du), shift_up(j_pp)
        side = (act[CURVATURE_PIECE] < 0).view(np.int8)
        j_next, j_prev, j_d = (x.curv_j[side, i, np.arange(self.nk)] for i in range(3))
        r_u = x.g_u + j_du * yd + j_pu * yp + j_prev * zz + shift_down(j_next * zz)
        r_d = g_d + yd - yd1 + j_d * zz
        r_p = yp + j_du1 * yd1 + j_pp1 * yp1 + j_next * zz + shift_up(j_prev * zz)
        worst = 0.0
        inf = np.inf
        for value, lo, hi, r in ((x.u, b.u_lo, b.u_hi, r_u), (x.d, -inf, inf, r_d),
                                 (x.phi, -b.phi_max, b.phi_max, r_p)):
            # At a lower bound the Lagrangian gradient may point up (r ≥ 0), at an upper one down.
            r = np.where(value <= lo + SET_TOL, np.minimum(r, 0.0), np.where(value >= hi - SET_TOL, np.maximum(r, 0.0), r))
            worst = max(worst, float(np.abs(r).max()))
        scale = max(1.0, float(np.abs(x.g_u).max()), float(np.abs(g_d).max()))
        return worst / scale

    def hessian(self, x: Iterate, y: tuple[Array, Array] | None) -> tuple[Array, Array, Array]:
        """The QP Hessian's (u_k, φ_k) blocks: the cost's h_u plus the model rows' curvature times their
        multipliers y of the last QP (none: Gauss-Newton), each 2×2 block's eigenvalues held at least
        HESSIAN_FLOOR·h_u so that the QP stays convex. Returns the u diagonal, the u_k–φ_k entries (0 at k = 0,
        φ_0 being fixed) and the φ diagonal per stage (of φ_{k+1}, from the next block; 0 in the last)."""
        nk = self.nk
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
        floor = HESSIAN_FLOOR * x.h_u
        lam1, lam2 = np.maximum(lam1, floor), np.maximum(lam2, floor)
        lam2[0] = 0.0  # the block at k = 0 is u_0's alone
        h_u = lam1 * c * c + lam2 * s * s
        h_up = (lam1 - lam2) * c * s
        h_pp = lam1 * s * s + lam2 * c * c
        h_u[0] = max(float(p[0]), float(floor[0]))
        h_up[0] = 0.0
        return h_u, h_up, shift_up(h_pp)

    def jacobian(self, x: Iterate) -> tuple[Array, Array, Array]:
        """∂c_d/∂u_k (= ∂c_d/∂φ_k), ∂c_φ/∂u_k and ∂c_φ/∂φ_k of the model rows at x."""
        ds, a = self.ds, self.ds / self.ego.lr
        sec2 = 1.0 + x.tan_h * x.tan_h
        return -ds * sec2, -a * np.cos(x.phi_from) * sec2, -1.0 - a * x.sin_u * x.tan_h * x.sec_h

