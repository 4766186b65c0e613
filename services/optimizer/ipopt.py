"""The PO NLP (services/optimizer/problem.py) in CasADi, solved by IPOPT: the reference solver and the SQP's backup."""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from common.model import (
    Array,
    PathStatus,
)
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.outcome import fallback_solution, guarded_solve
from services.optimizer.problem import (
    FrenetSolution,
    NlpData,
    PathProblem,
    curvature_limit,
)

IPOPT_CONVERGED = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
"""IPOPT's return statuses of a converged solve (its `stats()["return_status"]`); any other is a FALLBACK."""


class IpoptPathSolver:
    """The PO NLP in CasADi (SX, exact Hessian) solved by IPOPT; built once, reused per call.

    Variables are interleaved per stage, [u_k, α_{k+1}, d_{k+1}, φ_{k+1}] for k = 0..n−2, and so
    are the constraints (the model rows, the corridor rows and the curvature rows of knot k+1), which
    keeps the KKT matrix banded for the sparse factorisation.
    """

    name = "ipopt"

    def __init__(self, config: OptimizerConfig, ego: Vehicle, n: int, ds: float):
        if n < 3 or not ds > 0:
            raise ValueError(f"need n ≥ 3 knots and Δs > 0, got n={n}, ds={ds}")
        self.config = config
        self.ego = ego
        self.n = n
        self.ds = float(ds)
        m, nk = config.max_risk_terms, n - 1

        x = ca.SX.sym("x", 4 * nk)
        self._iu = np.arange(nk) * 4
        self._ia, self._id, self._iphi = self._iu + 1, self._iu + 2, self._iu + 3
        u, alpha, d_free, phi_free = (x[i.tolist()] for i in (self._iu, self._ia, self._id, self._iphi))

        d0, phi0 = ca.SX.sym("d0"), ca.SX.sym("phi0")
        centre, prev_d, prev_w = ca.SX.sym("centre", nk), ca.SX.sym("prev_d", nk), ca.SX.sym("prev_w", nk)
        w_open, psi_mid = ca.SX.sym("w_open", nk), ca.SX.sym("psi_mid", nk - 1)
        risk_d, risk_w = ca.SX.sym("risk_d", m, nk), ca.SX.sym("risk_w", m, nk)
        p = ca.vertcat(d0, phi0, centre, prev_d, prev_w, w_open, psi_mid, ca.vec(risk_d), ca.vec(risk_w))

        d_from, phi_from = ca.vertcat(d0, d_free[:-1]), ca.vertcat(phi0, phi_free[:-1])
        heading = phi_from + u
        g_d = d_free - (d_from + ca.tan(heading) * self.ds)
        g_phi = phi_free - (phi_from + self.ds / ego.lr * ca.sin(u) / ca.cos(heading))
        kappa = curvature_limit(ego, config)
        sec = 1.0 / ca.cos(heading)
        rows: list[ca.SX] = []
        for k in range(nk):
            rows += [g_d[k], g_phi[k], d_free[k] + alpha[k], d_free[k] - alpha[k]]
            if k < nk - 1:  # the polyline at knot k + 1: its turn against κ_lim times its mean segment length
                arc = self.ds - psi_mid[k] * d_free[k]
                turn = psi_mid[k] * arc + (heading[k + 1] - heading[k]) * self.ds
                reach = kappa * arc**2 * 0.5 * (sec[k] + sec[k + 1])
                rows += [turn - reach, turn + reach]
        g = ca.vertcat(*rows)

        c = config
        gap = risk_d - ca.repmat(d_free.T, m, 1)
        f = (
            c.q_d * ca.sum1(w_open * d_free**2)
            + c.q_u * ca.sumsqr(u)
            + c.lambda_curve * ca.sumsqr(ca.tan(u))
            + c.lambda_risk * ca.sum1(w_open * (d_free - centre) ** 2)
            + c.lambda_dyn * ca.sum1(ca.sum2(risk_w / (gap**2 + c.dyn_eps)))
            + c.lambda_alpha * ca.sumsqr(alpha)
            + c.lambda_consistency * ca.sum1(prev_w * (d_free - prev_d) ** 2)
        )
        opts: dict[str, Any] = {
            "ipopt.print_level": c.print_level,
            "ipopt.sb": "yes",
            "ipopt.max_iter": c.max_iter,
            "ipopt.max_cpu_time": c.max_cpu_time,
            "print_time": False,
            "verbose_init": False,
            "error_on_fail": False,
        }
        self._nlp = ca.nlpsol("po_ipopt", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts)

    # Per-call vectors ------------------------------------------------------------------
    def _parameters(self, data: NlpData) -> Array:
        return np.concatenate(
            [
                [data.d0, data.phi0],
                data.centre[1:],
                data.prev_d[1:],
                data.prev_w[1:],
                data.w_open[1:],
                data.curv_psi,
                data.risk_d[:, 1:].ravel(order="F"),
                data.risk_w[:, 1:].ravel(order="F"),
            ]
        )

    def _stage_major(self, u: Array, alpha: Array, d: Array, phi: Array) -> Array:
        return np.column_stack([u, alpha, d, phi]).ravel()

    def _row_bounds(self, data: NlpData) -> tuple[Array, Array]:
        """lbg, ubg in the order of g: per stage the model rows, the corridor rows, the curvature rows."""
        nk, inf = self.n - 1, np.inf
        zeros = np.zeros(nk)
        lo = np.column_stack([zeros, zeros, data.d_lb[1:], np.full(nk, -inf)])
        hi = np.column_stack([zeros, zeros, np.full(nk, inf), data.d_ub[1:]])
        curv_lo = np.column_stack([np.full(nk - 1, -inf), np.zeros(nk - 1)])  # turn − reach ≤ 0 ≤ turn + reach
        curv_hi = np.column_stack([np.zeros(nk - 1), np.full(nk - 1, inf)])
        lbg = np.concatenate([np.c_[lo[:-1], curv_lo].ravel(), lo[-1]])
        ubg = np.concatenate([np.c_[hi[:-1], curv_hi].ravel(), hi[-1]])
        return lbg, ubg

    def solve(self, problem: PathProblem) -> FrenetSolution:
        return guarded_solve(self, problem, self._solve)

    def _solve(self, problem: PathProblem, data: NlpData) -> FrenetSolution:
        c, nk, inf = self.config, self.n - 1, np.inf
        lbx = self._stage_major(data.u_lo, np.zeros(nk), np.full(nk, -inf), np.full(nk, -c.phi_max))
        ubx = self._stage_major(data.u_hi, np.full(nk, inf), np.full(nk, inf), np.full(nk, c.phi_max))
        lbg, ubg = self._row_bounds(data)
        alpha0 = np.maximum(np.maximum(data.d_lb - data.guess_d, data.guess_d - data.d_ub), 0.0)
        x0 = self._stage_major(data.guess_u, alpha0[1:], data.guess_d[1:], data.guess_phi[1:])

        t0 = time.perf_counter()
        sol = self._nlp(x0=x0, p=self._parameters(data), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        solve_ms = 1e3 * (time.perf_counter() - t0)
        stats = self._nlp.stats()
        iterations = int(stats.get("iter_count", 0))
        return_status = str(stats.get("return_status", "unknown"))

        xs = np.asarray(sol["x"], dtype=float).ravel()
        cost = float(sol["f"])
        d = np.r_[data.d0, xs[self._id]]
        phi = np.r_[data.phi0, xs[self._iphi]]
        u = xs[self._iu]
        alpha = np.r_[0.0, np.clip(xs[self._ia], 0.0, None)]
        if return_status not in IPOPT_CONVERGED or not (np.all(np.isfinite(xs)) and np.isfinite(cost)):
            return fallback_solution(problem, self.name, f"ipopt: {return_status}", iterations=iterations,
                                     solve_ms=solve_ms, alpha_max=c.alpha_max)
        notes = [return_status]
        if data.open_knots < self.n:
            notes.append(f"planned to the first blocked knot, {self.n - data.open_knots} knots past it free")
        return FrenetSolution(
            status=PathStatus.OPTIMAL,  # converged: honest_status says what it is
            s=data.s,
            d=d,
            phi=phi,
            u=u,
            alpha=alpha,
            cost=cost,
            iterations=iterations,
            solve_ms=solve_ms,
            max_slack=float(alpha.max()),
            solver=self.name,
            message="; ".join(notes),
        )
