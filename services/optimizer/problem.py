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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Protocol, TypeGuard

import numpy as np

from common.model import (
    Array,
    Corridor,
    EgoFrenet,
    Path,
    PathStatus,
)
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig

if TYPE_CHECKING:  # the solvers import this module
    from services.optimizer.ipopt import IpoptPathSolver
    from services.optimizer.sqp import SqpPathSolver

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
    ego: Vehicle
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


def _usable(path: Path | None) -> TypeGuard[Path]:
    if path is None or len(path.s) < 2:
        return False
    finite = np.isfinite(path.s).all() and np.isfinite(path.d).all() and np.isfinite(path.phi).all()
    return bool(finite and np.isfinite(path.u).all() and (np.diff(path.s) > 0).all())


def nlp_data(problem: PathProblem, config: OptimizerConfig, ego: Vehicle, n: int, ds: float) -> NlpData:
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

