"""Path Optimizer (PO): the NLP of the paper's Sec. III-D.

Decision variables, k = knot index, n knots Δs apart:
    d_k, φ_k (k = 1..n−1; d_0 = d̂, φ_0 = φ̂ are parameters), u_k (k = 0..n−2), α_k (k = 1..n−1).
Constraints (multiple shooting, space-domain bicycle model):
    d_{k+1} = d_k + tan(φ_k + u_k)·Δs,   φ_{k+1} = φ_k + Δs/ℓr · sin u_k / cos(φ_k + u_k),
    d_lb,k − α_k ≤ d_k ≤ d_ub,k + α_k as two rows of g (d_k + α_k ≥ d_lb,k, d_k − α_k ≤ d_ub,k),
    u_min − ū_k ≤ u_k ≤ u_max − ū_k, ū_k = atan(ℓr/Δs · Δψ̄_k), |φ_k| ≤ φ_max, 0 ≤ α_k ≤ ᾱ as
    variable bounds; the u bounds are also clipped to |u_k| ≤ π/2 − φ_max − 0.1 so φ + u never
    reaches the model's singularity. Blocked knots (d_lb > d_ub) are held at their midpoint.
The corridor enters only through lbg/ubg and the curvature limits only through lbx/ubx, so a
solver is built once for (n, Δs, ego, config) and each call only sets numbers.

Two PathSolvers solve this NLP: `ipopt` (CasADi + IPOPT, the reference) and `sqp` (the
default: SQP on the banded KKT system of the stage-ordered problem, numpy + LAPACK; same
optimum, `fcp bench optimizer` compares them).

A solve is a pure function of its PathProblem (the warm start comes from `problem.previous`, not
from solver state), so a recorded cycle replays to the same path.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import casadi as ca
import numpy as np
from scipy.linalg import get_lapack_funcs

from common.frenet import ReferencePath, wrap_angle
from common.model import (
    Array,
    Corridor,
    EgoFrenet,
    EgoShape,
    FrenetScene,
    Partition,
    Path,
    PathResult,
    PathStatus,
)
from services.bounds import core as bounds
from services.bounds.config import BoundsConfig
from services.optimizer.config import OptimizerConfig

SLACK_TOL = 1e-4
"""Largest slack α [m] a converged solve may use and still be OPTIMAL (else SLACKED)."""

# |φ + u| stays at least this far below π/2 [rad], where the Frenet model is singular.
_SINGULARITY_MARGIN = 0.1
_CONVERGED = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


class ProblemError(ValueError):
    """A PathProblem the NLP cannot take (wrong sizes, non-finite values)."""


@dataclass(frozen=True)
class PathProblem:
    """One PO call: the ego, its corridor, Δψ̄ of the reference and the risk rows.

    `delta_psi_ref[k]` = Δψ̄_k = ψ(s_{k+1}) − ψ(s_k) [rad], length n−1; `risk_d[i, k]` is the
    lateral position d̂_ik [m] of risk i at knot k, NaN where it has no weight (shape (m, n),
    any m ≥ 0); `previous` is the last published path (warm start and consistency term);
    `start`, when given, replaces the warm start only (a re-solve from an earlier solution on
    the same knots), not the consistency term.
    """

    ego: EgoFrenet
    corridor: Corridor
    delta_psi_ref: Array
    risk_d: Array = field(default_factory=lambda: np.empty((0, 0)))
    previous: Path | None = None
    start: FrenetSolution | None = None

    @property
    def n(self) -> int:
        return len(self.corridor.s)


@dataclass(frozen=True)
class FrenetSolution:
    """A solver's answer in the Frenet frame: s, d [m], φ [rad] at n knots, u [rad] at n−1, α [m] at n (α_0 = 0).

    `max_slack` [m] is the largest α_k or violation of the corridor as given, so a blocked knot
    held at its midpoint shows as slack; OPTIMAL needs it ≤ SLACK_TOL. `stop_s` [m] is the s of
    the corridor's first blocked knot (None when open); a converged solve on such a corridor is
    BLOCKED, whatever its slack: the path is drivable only before stop_s.
    """

    status: PathStatus
    s: Array
    d: Array
    phi: Array
    u: Array
    alpha: Array
    cost: float
    iterations: int
    solve_ms: float
    max_slack: float
    solver: str
    message: str = ""
    stop_s: float | None = None


class PathSolver(Protocol):
    """Solves the PO NLP for problems of a fixed size; never raises (failures → FALLBACK)."""

    name: str
    ego: EgoShape
    n: int
    ds: float

    def solve(self, problem: PathProblem) -> FrenetSolution: ...


# -- the numbers of one call, shared by every solver of this NLP ----------------------------
@dataclass(frozen=True)
class NlpData:
    """Per-call values of the NLP, per-knot arrays of length n (entries at k = 0 unused) [m, rad].

    `d_lb`/`d_ub` have blocked knots (d_lb > d_ub) replaced by their midpoint; `u_lo`/`u_hi`
    (n−1) are the bounds on u_k from u_k + ū_k ∈ [u_min, u_max]; `risk_d`/`risk_w` are (M, n)
    with zeros where a row has no value; `prev_d`/`prev_w` the previous path on this grid and
    where it covers it; `guess_*` the initial point.
    """

    s: Array
    d0: float
    phi0: float
    d_lb: Array
    d_ub: Array
    centre: Array
    u_bar: Array
    u_lo: Array
    u_hi: Array
    risk_d: Array
    risk_w: Array
    prev_d: Array
    prev_w: Array
    guess_d: Array
    guess_phi: Array
    guess_u: Array
    blocked_knots: int
    n_risk: int = 0  # rows of risk_d/risk_w in use


def _open_corridor(d_lb: Array, d_ub: Array) -> tuple[Array, Array]:
    """Bounds with blocked knots (d_lb > d_ub) collapsed to their midpoint [m].

    The tracker stops before such knots, but the path through them must still exist.
    """
    mid = 0.5 * (d_lb + d_ub)
    blocked = d_lb > d_ub
    return np.where(blocked, mid, d_lb), np.where(blocked, mid, d_ub)


def nearest_risk_rows(risk_d: Array, s: Array, ego: EgoFrenet, m: int) -> Array:
    """The m rows of `risk_d` (NaN = no value) whose nearest valued knot is closest to the ego."""
    valued = np.isfinite(risk_d)
    rows = risk_d[valued.any(axis=1)]
    if len(rows) <= m:
        return rows
    dist = np.hypot(s[None, :] - ego.s, np.nan_to_num(rows, nan=np.inf) - ego.d)
    return rows[np.argsort(dist.min(axis=1), kind="stable")[:m]]


def _resample(path: Path, s: Array) -> tuple[Array, Array, Array]:
    """Previous d, φ at knots s and u at s[:-1], held constant beyond its ends."""
    u_s = path.s[: len(path.u)]
    u = np.interp(s[:-1], u_s, path.u) if len(path.u) else np.zeros(len(s) - 1)
    return np.interp(s, path.s, path.d), np.interp(s, path.s, path.phi), u


def _usable(path: Path | None) -> bool:
    if path is None or len(path.s) < 2:
        return False
    finite = np.isfinite(path.s).all() and np.isfinite(path.d).all() and np.isfinite(path.phi).all()
    return bool(finite and np.isfinite(path.u).all() and (np.diff(path.s) > 0).all())


def nlp_data(problem: PathProblem, config: OptimizerConfig, ego: EgoShape, n: int, ds: float) -> NlpData:
    """Check a problem against the solver's (n, Δs) and turn it into NLP numbers; raises ProblemError."""
    c = problem.corridor
    s = np.asarray(c.s, dtype=float)
    if len(s) != n or len(c.d_lb) != n or len(c.d_ub) != n or np.shape(c.blocked) != (n,):
        raise ProblemError(f"corridor has {len(s)} knots, solver was built for n={n}")
    if not np.abs(np.diff(s) - ds).max() <= 1e-9 + 1e-6 * ds:
        raise ProblemError(f"corridor spacing is not the solver's Δs={ds} m")
    dpsi = np.asarray(problem.delta_psi_ref, dtype=float)
    if dpsi.shape != (n - 1,):
        raise ProblemError(f"delta_psi_ref has shape {dpsi.shape}, expected ({n - 1},)")
    e = problem.ego
    d_lb_in, d_ub_in = np.asarray(c.d_lb, dtype=float), np.asarray(c.d_ub, dtype=float)
    for name, finite in (("ego", math.isfinite(e.s) and math.isfinite(e.d) and math.isfinite(e.phi)),
                         ("corridor", np.isfinite(s).all() and np.isfinite(d_lb_in).all() and np.isfinite(d_ub_in).all()),
                         ("Δψ̄", np.isfinite(dpsi).all())):
        if not finite:
            raise ProblemError(f"non-finite {name} input")
    risk = np.asarray(problem.risk_d, dtype=float)
    if risk.size == 0:
        risk = np.empty((0, n))
    if risk.ndim != 2 or risk.shape[1] != n:
        raise ProblemError(f"risk_d has shape {risk.shape}, expected (m, {n})")

    d_lb, d_ub = _open_corridor(d_lb_in, d_ub_in)
    u_bar = np.arctan(ego.lr / ds * dpsi)
    # Bounded away from the singularity |φ + u| = π/2 given |φ| ≤ φ_max.
    u_abs = np.pi / 2 - config.phi_max - _SINGULARITY_MARGIN
    u_hi = np.clip(ego.u_max - u_bar, -u_abs, u_abs)
    u_lo = np.minimum(np.clip(-ego.u_max - u_bar, -u_abs, u_abs), u_hi)

    rows = nearest_risk_rows(risk, s, e, config.max_risk_terms)
    risk_d = np.zeros((config.max_risk_terms, n))
    risk_w = np.zeros((config.max_risk_terms, n))
    valued = np.isfinite(rows)
    risk_w[: len(rows)] = valued
    risk_d[: len(rows)] = np.where(valued, rows, 0.0)

    prev = problem.previous if _usable(problem.previous) else None
    if prev is not None:
        prev_d, guess_phi, guess_u = _resample(prev, s)
        prev_w = ((s >= prev.s[0]) & (s <= prev.s[-1])).astype(float)
        guess_d = prev_d.copy()
        guess_d[0] = e.d
    else:
        prev_d, prev_w = np.zeros(n), np.zeros(n)
    start = problem.start
    if (start is not None and len(start.d) == n and len(start.u) == n - 1
            and np.isfinite(start.d).all() and np.isfinite(start.u).all()):
        guess_d, guess_phi, guess_u = start.d.copy(), start.phi.copy(), start.u.copy()
        guess_d[0] = e.d
    elif prev is None:
        # Straight along the ego heading, kept in the corridor.
        guess_d = np.clip(e.d + np.tan(np.clip(e.phi, -config.phi_max, config.phi_max)) * (s - s[0]), d_lb, d_ub)
        guess_d[0] = e.d
        slope = np.arctan(np.diff(guess_d) / ds)
        guess_phi = np.r_[e.phi, slope[1:], slope[-1]]
        guess_u = np.zeros(n - 1)
    return NlpData(
        s=s,
        d0=float(e.d),
        phi0=float(e.phi),
        d_lb=d_lb,
        d_ub=d_ub,
        centre=0.5 * (d_lb + d_ub),
        u_bar=u_bar,
        u_lo=u_lo,
        u_hi=u_hi,
        risk_d=risk_d,
        risk_w=risk_w,
        prev_d=prev_d,
        prev_w=prev_w,
        guess_d=guess_d,
        guess_phi=np.clip(guess_phi, -config.phi_max, config.phi_max),
        guess_u=np.clip(guess_u, u_lo, u_hi),
        blocked_knots=int(np.count_nonzero(d_lb_in > d_ub_in)),
        n_risk=len(rows),
    )


def fallback_solution(
    problem: PathProblem, solver: str, message: str, iterations: int = 0, solve_ms: float = 0.0
) -> FrenetSolution:
    """The safe path when a solve fails: the previous path resampled onto the new knots if there
    is one, else d held at the ego's d clipped into the corridor, φ = u = 0. Always finite."""
    c = problem.corridor
    s = np.asarray(c.s, dtype=float)
    n = len(s)
    if n < 2 or not np.all(np.isfinite(s)):
        # No usable knots: a 1 m grid from the ego so the result is still a well-formed path.
        s0 = problem.ego.s if np.isfinite(problem.ego.s) else 0.0
        n = max(n, 2)
        s = s0 + np.arange(n, dtype=float)
    if _usable(problem.previous):
        d, phi, u = _resample(problem.previous, s)
        message += "; fallback: previous path"
    else:
        d_hat = problem.ego.d if np.isfinite(problem.ego.d) else 0.0
        lb = np.asarray(c.d_lb, dtype=float)
        ub = np.asarray(c.d_ub, dtype=float)
        if lb.shape == ub.shape == (n,):
            lb, ub = _open_corridor(lb, ub)
            # fmax/fmin ignore NaN bounds.
            d = np.fmin(np.fmax(np.full(n, d_hat), lb), ub)
        else:
            d = np.full(n, d_hat)
        phi, u = np.zeros(n), np.zeros(n - 1)
        message += "; fallback: hold clipped ego d"
    return FrenetSolution(
        status=PathStatus.FALLBACK,
        s=s,
        d=d,
        phi=phi,
        u=u,
        alpha=np.zeros(n),
        cost=float("nan"),
        iterations=iterations,
        solve_ms=solve_ms,
        max_slack=0.0,
        solver=solver,
        message=message,
        stop_s=c.first_blocked_s if np.shape(c.blocked) == np.shape(c.s) else None,
    )


def guarded_solve(
    solver: IpoptPathSolver | SqpPathSolver, problem: PathProblem,
    solve: Callable[[PathProblem, NlpData], FrenetSolution],
) -> FrenetSolution:
    """`solve(problem, data)` behind the PathSolver contract: a problem the NLP cannot take or
    any exception inside the solver becomes a FALLBACK solution with the reason."""
    try:
        data = nlp_data(problem, solver.config, solver.ego, solver.n, solver.ds)
    except ProblemError as err:
        return fallback_solution(problem, solver.name, f"rejected: {err}")
    try:
        solution = solve(problem, data)
    except Exception as err:  # noqa: BLE001 — a solver failure must never leave the core
        return fallback_solution(problem, solver.name, f"solver error: {type(err).__name__}: {err}")
    if solution.status is not PathStatus.FALLBACK and not all(
        np.all(np.isfinite(a)) for a in (solution.d, solution.phi, solution.u)
    ):
        return fallback_solution(problem, solver.name, "solver returned a non-finite path")
    return honest_status(problem, solution)


def honest_status(problem: PathProblem, solution: FrenetSolution) -> FrenetSolution:
    """A converged solution on a corridor blocked anywhere (`Corridor.blocked`) is BLOCKED at the
    first blocked knot, never OPTIMAL or SLACKED through it; every solution carries that stop_s."""
    stop_s = problem.corridor.first_blocked_s
    if stop_s is None:
        return solution
    if solution.status in (PathStatus.OPTIMAL, PathStatus.SLACKED):
        c = problem.corridor
        before = np.asarray(c.s) < stop_s
        excess = np.maximum(np.asarray(c.d_lb) - solution.d, solution.d - np.asarray(c.d_ub))[before][1:]
        note = f"blocked at s = {stop_s:.2f} m, slack {max(excess.max(initial=0.0), 0.0):.2g} m before it"
        return replace(solution, status=PathStatus.BLOCKED, stop_s=stop_s, message=f"{solution.message}; {note}")
    return replace(solution, stop_s=stop_s)


# -- IPOPT ---------------------------------------------------------------------------------
class IpoptPathSolver:
    """The PO NLP in CasADi (SX, exact Hessian) solved by IPOPT; built once, reused per call.

    Variables are interleaved per stage, [u_k, α_{k+1}, d_{k+1}, φ_{k+1}] for k = 0..n−2, and so
    are the constraints, which keeps the KKT matrix banded for the sparse factorisation.
    """

    name = "ipopt"

    def __init__(self, config: OptimizerConfig, ego: EgoShape, n: int, ds: float):
        if n < 2 or not ds > 0:
            raise ValueError(f"need n ≥ 2 knots and Δs > 0, got n={n}, ds={ds}")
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
        risk_d, risk_w = ca.SX.sym("risk_d", m, nk), ca.SX.sym("risk_w", m, nk)
        p = ca.vertcat(d0, phi0, centre, prev_d, prev_w, ca.vec(risk_d), ca.vec(risk_w))

        d_from, phi_from = ca.vertcat(d0, d_free[:-1]), ca.vertcat(phi0, phi_free[:-1])
        heading = phi_from + u
        g_d = d_free - (d_from + ca.tan(heading) * self.ds)
        g_phi = phi_free - (phi_from + self.ds / ego.lr * ca.sin(u) / ca.cos(heading))
        g = ca.vec(ca.horzcat(g_d, g_phi, d_free + alpha, d_free - alpha).T)

        c = config
        gap = risk_d - ca.repmat(d_free.T, m, 1)
        f = (
            c.q_d * ca.sumsqr(d_free)
            + c.q_u * ca.sumsqr(u)
            + c.lambda_curve * ca.sumsqr(ca.tan(u))
            + c.lambda_risk * ca.sumsqr(d_free - centre)
            + c.lambda_dyn * ca.sum1(ca.sum2(risk_w / (gap**2 + c.dyn_eps)))
            + c.lambda_alpha * ca.sumsqr(alpha)
            + c.lambda_consistency * ca.sum1(prev_w * (d_free - prev_d) ** 2)
        )
        opts = {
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
                data.risk_d[:, 1:].ravel(order="F"),
                data.risk_w[:, 1:].ravel(order="F"),
            ]
        )

    def _stage_major(self, u: Array, alpha: Array, d: Array, phi: Array) -> Array:
        return np.column_stack([u, alpha, d, phi]).ravel()

    def solve(self, problem: PathProblem) -> FrenetSolution:
        return guarded_solve(self, problem, self._solve)

    def _solve(self, problem: PathProblem, data: NlpData) -> FrenetSolution:
        c, nk, inf = self.config, self.n - 1, np.inf
        alpha_max = c.alpha_max
        lbx = self._stage_major(data.u_lo, np.zeros(nk), np.full(nk, -inf), np.full(nk, -c.phi_max))
        ubx = self._stage_major(data.u_hi, np.full(nk, alpha_max), np.full(nk, inf), np.full(nk, c.phi_max))
        lbg = np.column_stack([np.zeros(nk), np.zeros(nk), data.d_lb[1:], np.full(nk, -inf)]).ravel()
        ubg = np.column_stack([np.zeros(nk), np.zeros(nk), np.full(nk, inf), data.d_ub[1:]]).ravel()
        alpha0 = np.clip(np.maximum(data.d_lb - data.guess_d, data.guess_d - data.d_ub), 0.0, alpha_max)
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
        if return_status not in _CONVERGED or not (np.all(np.isfinite(xs)) and np.isfinite(cost)):
            return fallback_solution(
                problem, self.name, f"ipopt: {return_status}", iterations=iterations, solve_ms=solve_ms
            )
        # Against the corridor as given, so a blocked knot held at its midpoint counts as slack.
        cor = problem.corridor
        excess = np.maximum(np.asarray(cor.d_lb) - d, d - np.asarray(cor.d_ub))[1:]
        max_slack = float(max(alpha.max(), excess.max(initial=0.0)))
        status = PathStatus.OPTIMAL if max_slack <= SLACK_TOL else PathStatus.SLACKED
        notes = [return_status]
        if data.blocked_knots:
            notes.append(f"{data.blocked_knots} blocked knots at midpoint")
        return FrenetSolution(
            status=status,
            s=data.s,
            d=d,
            phi=phi,
            u=u,
            alpha=alpha,
            cost=cost,
            iterations=iterations,
            solve_ms=solve_ms,
            max_slack=max_slack,
            solver=self.name,
            message="; ".join(notes),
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


def _box_rule(value: Array, lo: Array | float, hi: Array | float, current: Array, force: Array) -> Array:
    """Primal-dual active-set update (−1 lower, 0 free, +1 upper): a free variable past a bound
    is fixed there; a fixed one is released when its multiplier (the Lagrangian gradient
    `force`) has the wrong sign."""
    new = (value > hi + _SET_TOL).view(np.int8) - (value < lo - _SET_TOL).view(np.int8)
    keep = ((current < 0) & (force >= 0.0)) | ((current > 0) & (force <= 0.0))
    return np.where(keep, current, new)


def _slack_rule(value: Array, lb: Array, ub: Array, current: Array) -> Array:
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

    def __init__(self, config: OptimizerConfig, ego: EgoShape, n: int, ds: float):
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

    def _qp(self, x: _Point, b: _Boxes, act: Array) -> tuple[Array, Array] | None:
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


class BackedUpPathSolver:
    """`primary`, and `backup` on the same problem when the primary fails (FALLBACK): the SQP's
    rare slow convergence (hundreds of iterations, past its CPU-time limit) costs one IPOPT call,
    not a cycle on the previous path. The result names the solver that produced it."""

    def __init__(self, primary: PathSolver, backup: PathSolver):
        self.primary, self.backup = primary, backup
        self.name, self.ego, self.n, self.ds = primary.name, primary.ego, primary.n, primary.ds

    def solve(self, problem: PathProblem) -> FrenetSolution:
        first = self.primary.solve(problem)
        if first.status is not PathStatus.FALLBACK:
            return first
        second = self.backup.solve(problem)
        if second.status is PathStatus.FALLBACK:
            return first
        return replace(second, solve_ms=first.solve_ms + second.solve_ms,
                       message=f"{self.primary.name} failed ({first.message}); {second.solver}: {second.message}")


SolverFactory = Callable[[OptimizerConfig, EgoShape, int, float], PathSolver]
SOLVERS: dict[str, SolverFactory] = {"ipopt": IpoptPathSolver, "sqp": SqpPathSolver}
"""PathSolver factories by `OptimizerConfig.solver` name."""


def make_solver(config: OptimizerConfig, ego: EgoShape, n: int, ds: float) -> PathSolver:
    """The solver `config.solver` for n knots Δs [m] apart (builds its NLP once)."""
    try:
        factory = SOLVERS[config.solver]
    except KeyError:
        raise ValueError(f"unknown path solver {config.solver!r}; known: {sorted(SOLVERS)}") from None
    primary = factory(config, ego, n, ds)
    if config.backup_solver in ("none", config.solver):
        return primary
    return BackedUpPathSolver(primary, SOLVERS[config.backup_solver](config, ego, n, ds))


# -- the stage --------------------------------------------------------------------------------
def to_map(s: Array, d: Array, phi: Array, u: Array, ref: ReferencePath) -> Path:
    """A Frenet path with its map-frame x, y [m], yaw [rad] and geometric curvature κ [1/m].

    κ is dθ/dl of the knot polyline: the heading change of consecutive segments over the mean of
    their lengths at interior knots, copied from the neighbour at both ends.
    """
    s, d, phi, u = (np.asarray(a, dtype=float) for a in (s, d, phi, u))
    xy = ref.to_cartesian(s, d)
    yaw = ref.map_yaw(phi, s)
    seg = np.diff(xy, axis=0)
    kappa = np.zeros(len(s))
    if len(s) >= 3:
        theta = np.arctan2(seg[:, 1], seg[:, 0])
        length = np.linalg.norm(seg, axis=1)
        mean_len = 0.5 * (length[1:] + length[:-1])
        kappa[1:-1] = wrap_angle(np.diff(theta)) / np.where(mean_len > 1e-12, mean_len, np.inf)
        kappa[0], kappa[-1] = kappa[1], kappa[-2]
    return Path(s=s, d=d, phi=phi, u=u, x=xy[:, 0], y=xy[:, 1], yaw=yaw, kappa=kappa)


def risk_rows(scene: FrenetScene, partition: Partition, s: Array) -> Array:
    """Risk rows d̂_ik [m] at knots s (NaN = no weight): each dynamic obstacle's prediction,
    then each static obstacle the Decision Governor left as a risk, at its centre d over its s-span."""
    n = len(s)
    rows: list[Array] = []
    for ob in scene.dynamic:
        if ob.predicted_d is None:
            continue
        row = np.full(n, np.nan)
        pred = np.asarray(ob.predicted_d, dtype=float)[:n]
        row[: len(pred)] = pred
        rows.append(row)
    risky = set(partition.risk)
    for ob in scene.static:
        if ob.id in risky and len(ob.points):
            rows.append(np.where((s >= ob.s_min) & (s <= ob.s_max), ob.d, np.nan))
    return np.array(rows) if rows else np.empty((0, n))


def path_problem(
    scene: FrenetScene, partition: Partition, corridor: Corridor, ref: ReferencePath, previous: Path | None = None
) -> PathProblem:
    """The PO call of a cycle: ū from the reference at the corridor's knots, risk rows from the scene."""
    s = np.asarray(corridor.s, dtype=float)
    return PathProblem(
        ego=scene.ego,
        corridor=corridor,
        delta_psi_ref=ref.heading_changes(s),
        risk_d=risk_rows(scene, partition, s),
        previous=previous,
    )


def plan_path(
    solver: PathSolver,
    scene: FrenetScene,
    partition: Partition,
    corridor: Corridor,
    ref: ReferencePath,
    previous: Path | None = None,
    bounds_config: BoundsConfig | None = None,
) -> PathResult:
    """The PO stage: ū from the reference, risk rows from the scene, a solve, map-frame path.

    A static obstacle the Decision Governor left as a risk is never driven through: after the
    first solve it bounds the corridor (Algorithm 1, `bounds_config`) on the side the path
    passes it, and the path is solved again in that corridor from the first one
    (`hold_risk_sides`). Risk rows beyond the solver's M keep the nearest to the ego. Never
    raises for a solver failure: the result is then FALLBACK with a safe path and the reason in
    `message`; on a blocked corridor it is BLOCKED with `stop_s` (or FALLBACK with `stop_s`).
    """
    bounds_config = bounds_config or BoundsConfig()
    corridor = road_heading_allowance(scene, corridor, previous, solver.ego, bounds_config)
    problem = path_problem(scene, partition, corridor, ref, previous)
    sol = _guarded(solver, problem)
    if sol.status is not PathStatus.FALLBACK and partition.risk:
        held = hold_risk_sides(scene, partition, corridor, sol, solver.ego, bounds_config)
        if held is not corridor:
            held = road_heading_allowance(scene, held, previous, solver.ego, bounds_config)
            again = _guarded(solver, replace(problem, corridor=held, start=sol))
            sol = replace(again, solve_ms=sol.solve_ms + again.solve_ms, iterations=sol.iterations + again.iterations,
                          message=f"{again.message}; risk obstacles held on their side")
    return PathResult(
        status=sol.status,
        path=to_map(sol.s, sol.d, sol.phi, sol.u, ref),
        cost=sol.cost,
        iterations=sol.iterations,
        solve_ms=sol.solve_ms,
        max_slack=sol.max_slack,
        solver=sol.solver,
        message=sol.message,
        stop_s=sol.stop_s,
    )


def road_heading_allowance(scene: FrenetScene, corridor: Corridor, previous: Path | None, ego: EgoShape,
                           config: BoundsConfig) -> Corridor:
    """The corridor with its road-edge bounds pulled in by the ego's yaw: a car at heading φ to the
    path reaches ℓ/2·|sin φ| [m] further sideways with its corners than its half width. φ per knot is
    the previous path's at the same s (the path changes little from one cycle to the next), so this
    is the corner constraint linearised across cycles; obstacle bounds keep their safety buffers and
    are left alone. Knot 0 (the ego's own state) is unchanged, no open knot is closed, and a blocked
    (inverted) knot stays as it was."""
    if previous is None or len(previous.s) < 2:
        return corridor
    half = 0.5 * ego.width + config.ego_margin
    road_lb = scene.road.right + config.road_margin + half
    road_ub = scene.road.left - config.road_margin - half
    reach = 0.5 * ego.length * np.abs(np.sin(np.interp(corridor.s, previous.s, previous.phi)))
    reach[0] = 0.0
    d_lb, d_ub = np.asarray(corridor.d_lb, dtype=float), np.asarray(corridor.d_ub, dtype=float)
    ub = np.maximum(np.minimum(d_ub, road_ub - reach), np.minimum(d_lb, d_ub))
    lb = np.minimum(np.maximum(d_lb, road_lb + reach), np.maximum(ub, d_lb))
    if np.array_equal(lb, d_lb) and np.array_equal(ub, d_ub):
        return corridor
    return replace(corridor, d_lb=lb, d_ub=ub)


def _guarded(solver: PathSolver, problem: PathProblem) -> FrenetSolution:
    try:
        return solver.solve(problem)
    except Exception as err:  # noqa: BLE001 — a PathSolver must not raise; guard anyway
        return fallback_solution(problem, getattr(solver, "name", "?"), f"solver raised {type(err).__name__}: {err}")


def hold_risk_sides(
    scene: FrenetScene, partition: Partition, corridor: Corridor, sol: FrenetSolution, ego: EgoShape,
    bounds_config: BoundsConfig,
) -> Corridor:
    """The corridor with every static risk obstacle of `partition` bounding it on the side `sol`
    passes it (its mean d over the obstacle's s-span against the obstacle's centre d): from
    below when the path is to its left, as the Boundary Generator bounds an 𝒪^lb obstacle, so
    the clearance from its inflated outline is the one every bounded obstacle gets. Where that
    side does not fit (the corridor closes) the other side is taken if it fits; if neither
    does, the knots are blocked and the result BLOCKED before them. Returns `corridor` itself
    when no risk obstacle lies on the knots.
    """
    static = {o.id: o for o in scene.static}
    lower: list[str] = []
    upper: list[str] = []
    for oid in partition.risk:
        ob = static.get(oid)
        if ob is None or not len(ob.points):
            continue
        beside = (sol.s >= ob.s_min) & (sol.s <= ob.s_max)
        if not beside.any():
            continue
        left = float(np.mean(sol.d[beside])) >= ob.d
        first, second = (lower, upper) if left else (upper, lower)
        first.append(oid)
        if _held(scene, corridor, lower, upper, ego, bounds_config).blocked.sum() > corridor.blocked.sum():
            first.pop()
            second.append(oid)
            if _held(scene, corridor, lower, upper, ego, bounds_config).blocked.sum() > corridor.blocked.sum():
                second.pop()
                first.append(oid)  # neither side fits: the corridor closes here, the result is BLOCKED
    if not lower and not upper:
        return corridor
    return _held(scene, corridor, lower, upper, ego, bounds_config)


def _held(scene: FrenetScene, corridor: Corridor, lower: list[str], upper: list[str], ego: EgoShape,
          bounds_config: BoundsConfig) -> Corridor:
    """`corridor` narrowed by the bounds of the `lower`/`upper` obstacles (Algorithm 1)."""
    extra = bounds.corridor(scene, Partition(tuple(lower), tuple(upper), (), (), "risk-held"), ego, bounds_config)
    lb, ub = extra.d_lb, extra.d_ub
    if extra.s.shape != corridor.s.shape or not np.allclose(extra.s, corridor.s):
        lb, ub = np.interp(corridor.s, extra.s, lb), np.interp(corridor.s, extra.s, ub)
    d_lb, d_ub = np.maximum(corridor.d_lb, lb), np.minimum(corridor.d_ub, ub)
    return Corridor(s=corridor.s, d_lb=d_lb, d_ub=d_ub, blocked=corridor.blocked | (d_lb > d_ub))
