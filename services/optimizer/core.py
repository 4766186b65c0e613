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

A solve is a pure function of its PathProblem (the warm start comes from `problem.previous`, not
from solver state), so a recorded cycle replays to the same path.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np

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
    any m ≥ 0); `previous` is the last published path (warm start and consistency term).
    """

    ego: EgoFrenet
    corridor: Corridor
    delta_psi_ref: Array
    risk_d: Array = field(default_factory=lambda: np.empty((0, 0)))
    previous: Path | None = None

    @property
    def n(self) -> int:
        return len(self.corridor.s)


@dataclass(frozen=True)
class FrenetSolution:
    """A solver's answer in the Frenet frame: s, d [m], φ [rad] at n knots, u [rad] at n−1, α [m] at n (α_0 = 0).

    `max_slack` [m] is the largest α_k or violation of the corridor as given, so a blocked knot
    held at its midpoint shows as slack; OPTIMAL needs it ≤ SLACK_TOL.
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


class PathSolver(Protocol):
    """Solves the PO NLP for problems of a fixed size; never raises (failures → FALLBACK)."""

    name: str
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
    arrays = (path.s, path.d, path.phi, path.u)
    return all(np.all(np.isfinite(a)) for a in arrays) and bool(np.all(np.diff(path.s) > 0))


def nlp_data(problem: PathProblem, config: OptimizerConfig, ego: EgoShape, n: int, ds: float) -> NlpData:
    """Check a problem against the solver's (n, Δs) and turn it into NLP numbers; raises ProblemError."""
    c = problem.corridor
    s = np.asarray(c.s, dtype=float)
    if len(s) != n or len(c.d_lb) != n or len(c.d_ub) != n:
        raise ProblemError(f"corridor has {len(s)} knots, solver was built for n={n}")
    if not np.allclose(np.diff(s), ds, rtol=1e-6, atol=1e-9):
        raise ProblemError(f"corridor spacing is not the solver's Δs={ds} m")
    dpsi = np.asarray(problem.delta_psi_ref, dtype=float)
    if dpsi.shape != (n - 1,):
        raise ProblemError(f"delta_psi_ref has shape {dpsi.shape}, expected ({n - 1},)")
    e = problem.ego
    for name, values in (("ego", [e.s, e.d, e.phi]), ("corridor", [s, c.d_lb, c.d_ub]), ("Δψ̄", [dpsi])):
        if not all(np.all(np.isfinite(v)) for v in values):
            raise ProblemError(f"non-finite {name} input")
    risk = np.asarray(problem.risk_d, dtype=float)
    if risk.size == 0:
        risk = np.empty((0, n))
    if risk.ndim != 2 or risk.shape[1] != n:
        raise ProblemError(f"risk_d has shape {risk.shape}, expected (m, {n})")

    d_lb, d_ub = _open_corridor(np.asarray(c.d_lb, dtype=float), np.asarray(c.d_ub, dtype=float))
    u_bar = np.arctan(ego.lr / ds * dpsi)
    # Bounded away from the singularity |φ + u| = π/2 given |φ| ≤ φ_max.
    u_abs = np.pi / 2 - config.phi_max - _SINGULARITY_MARGIN
    u_hi = np.clip(ego.u_max - u_bar, -u_abs, u_abs)
    u_lo = np.minimum(np.clip(-ego.u_max - u_bar, -u_abs, u_abs), u_hi)

    rows = nearest_risk_rows(risk, s, e, config.max_risk_terms)
    risk_d = np.zeros((config.max_risk_terms, n))
    risk_w = np.zeros((config.max_risk_terms, n))
    risk_w[: len(rows)] = np.isfinite(rows)
    risk_d[: len(rows)] = np.nan_to_num(rows, nan=0.0)

    prev = problem.previous if _usable(problem.previous) else None
    if prev is not None:
        prev_d, guess_phi, guess_u = _resample(prev, s)
        prev_w = ((s >= prev.s[0]) & (s <= prev.s[-1])).astype(float)
        guess_d = prev_d.copy()
        guess_d[0] = e.d
    else:
        prev_d, prev_w = np.zeros(n), np.zeros(n)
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
        blocked_knots=int(np.count_nonzero(np.asarray(c.d_lb) > np.asarray(c.d_ub))),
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
    )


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
        try:
            data = nlp_data(problem, self.config, self.ego, self.n, self.ds)
        except ProblemError as err:
            return fallback_solution(problem, self.name, f"rejected: {err}")
        try:
            return self._solve(problem, data)
        except Exception as err:  # noqa: BLE001 — a solver failure must never leave the core
            return fallback_solution(problem, self.name, f"solver error: {type(err).__name__}: {err}")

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


SolverFactory = Callable[[OptimizerConfig, EgoShape, int, float], PathSolver]
SOLVERS: dict[str, SolverFactory] = {"ipopt": IpoptPathSolver}
"""PathSolver factories by `OptimizerConfig.solver` name."""


def make_solver(config: OptimizerConfig, ego: EgoShape, n: int, ds: float) -> PathSolver:
    """The solver `config.solver` for n knots Δs [m] apart (builds its NLP once)."""
    try:
        factory = SOLVERS[config.solver]
    except KeyError:
        raise ValueError(f"unknown path solver {config.solver!r}; known: {sorted(SOLVERS)}") from None
    return factory(config, ego, n, ds)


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


def plan_path(
    solver: PathSolver,
    scene: FrenetScene,
    partition: Partition,
    corridor: Corridor,
    ref: ReferencePath,
    previous: Path | None = None,
) -> PathResult:
    """The PO stage: ū from the reference, risk rows from the scene, one solve, map-frame path.

    Risk rows beyond the solver's M keep the nearest to the ego. Never raises for a solver
    failure: the result is then FALLBACK with a safe path and the reason in `message`.
    """
    s = np.asarray(corridor.s, dtype=float)
    problem = PathProblem(
        ego=scene.ego,
        corridor=corridor,
        delta_psi_ref=ref.heading_changes(s),
        risk_d=risk_rows(scene, partition, s),
        previous=previous,
    )
    try:
        sol = solver.solve(problem)
    except Exception as err:  # noqa: BLE001 — a PathSolver must not raise; guard anyway
        sol = fallback_solution(problem, getattr(solver, "name", "?"), f"solver raised {type(err).__name__}: {err}")
    return PathResult(
        status=sol.status,
        path=to_map(sol.s, sol.d, sol.phi, sol.u, ref),
        cost=sol.cost,
        iterations=sol.iterations,
        solve_ms=sol.solve_ms,
        max_slack=sol.max_slack,
        solver=sol.solver,
        message=sol.message,
    )
