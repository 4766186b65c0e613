"""Path Optimizer (PO): the NLP of the paper's Sec. III-D.

Decision variables, k = knot index, n knots Δs apart:
    d_k, φ_k (k = 1..n−1; d_0 = d̂, φ_0 = φ̂ are parameters), u_k (k = 0..n−2), α_k (k = 1..n−1).
Constraints (multiple shooting, space-domain bicycle model):
    d_{k+1} = d_k + tan(φ_k + u_k)·Δs,   φ_{k+1} = φ_k + Δs/ℓr · sin u_k / cos(φ_k + u_k),
    d_lb,k − α_k ≤ d_k ≤ d_ub,k + α_k as two rows of g (d_k + α_k ≥ d_lb,k, d_k − α_k ≤ d_ub,k), α_k ≥ 0:
    elastic, the penalty λ_α α² alone keeps α small, so every corridor has a solution; one that needs α_k > ᾱ
    leaves the corridor at knot k and is not driven past it (`honest_status`);
    u_min − ū_k ≤ u_k ≤ u_max − ū_k, ū_k = atan(ℓr/Δs · Δψ̄_k), |φ_k| ≤ φ_max as variable bounds; the u bounds
    are also clipped to |u_k| ≤ π/2 − φ_max − 0.1 so φ + u never reaches the model's singularity;
    the curvature rows (k = 1..n−2): h_k = φ_k + u_k is the heading of segment k against the reference, which
    at d_k runs r_k = Δs − ψ̄m_k·d_k per Δs (1 − κ_ref·d_k; ψ̄m_k = (Δψ̄_{k−1} + Δψ̄_k)/2 its turn at knot k), so
    the knot polyline turns there by ψ̄m_k + (h_k − h_{k−1})·Δs/r_k over a mean segment length
    r_k·(sec h_{k−1} + sec h_k)/2; the rows |ψ̄m_k·r_k + (h_k − h_{k−1})·Δs| ≤ κ_lim·r_k²·(sec h_{k−1} + sec h_k)/2
    keep the map path's curvature (`core.to_map`) within κ_lim (`curvature_limit`); the u bounds alone bound
    the model's turn rate, not the kink a jump of u makes.
A closed corridor (blocked from knot k_b on) is a short problem: the knots from k_b on constrain nothing the
car drives, so they have no corridor rows and no state or risk cost — only the steering cost, the model and
the curvature rows, so the path goes on past the stop as the car would, straight on at its heading there.
The corridor enters only through lbg/ubg and the curvature limits only through lbx/ubx and the curvature
rows' numbers, so a solver is built once for (n, Δs, ego, config) and each call only sets numbers.

Two PathSolvers solve this NLP: `ipopt` (CasADi + IPOPT, the reference) and `sqp` (the
default: SQP on the banded KKT system of the stage-ordered problem, numpy + LAPACK; same
optimum, `fcp bench optimizer` compares them); `solvers.py` builds them. What they share sits here and below:
this module (the problem, its numbers, the model), `budget.py` (what a call may spend, `Budget`) and
`outcome.py` (the status a solve has earned, the safe path when it failed).

A solve is a pure function of its PathProblem (the warm start comes from `problem.previous`, not
from solver state), so a recorded cycle replays to the same path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol, TypeGuard

import numpy as np

from common.model import (
    Array,
    Corridor,
    EgoFrenet,
    Path,
    PathStatus,
)
from common.scenario import Vehicle
from services.optimizer.budget import Budget
from services.optimizer.config import OptimizerConfig

SLACK_TOL = 1e-4
"""Largest slack α [m] a converged solve may use and still be OPTIMAL (else SLACKED)."""

# |φ + u| stays at least this far below π/2 [rad], where the Frenet model is singular.
_SINGULARITY_MARGIN = 0.1


class ProblemError(ValueError):
    """A PathProblem the NLP cannot take (wrong sizes, non-finite values)."""


@dataclass(frozen=True)
class PathProblem:
    """One PO call: the ego, its corridor, Δψ̄ of the reference and the risk rows.

    `delta_psi_ref[k]` = Δψ̄_k = ψ(s_{k+1}) − ψ(s_k) [rad], length n−1; `risk_d[i, k]` is the
    lateral position d̂_ik [m] of risk i at knot k, NaN where it has no weight (shape (m, n),
    any m ≥ 0); `previous` is the last published path (warm start and consistency term);
    `start`, when given, replaces the warm start only (a re-solve from an earlier solution on
    the same knots), not the consistency term; `budget`, when given, is what the call may spend, shared
    with the other solves of its cycle (None: a fresh `Budget` of the solver's config, no clock).
    """

    ego: EgoFrenet
    corridor: Corridor
    delta_psi_ref: Array
    risk_d: Array = field(default_factory=lambda: np.empty((0, 0)))
    previous: Path | None = None
    start: FrenetSolution | None = None
    budget: Budget | None = None

    @property
    def n(self) -> int:
        return len(self.corridor.s)


@dataclass(frozen=True)
class FrenetSolution:
    """A solver's answer in the Frenet frame: s, d [m], φ [rad] at n knots, u [rad] at n−1, α [m] at n (α_0 = 0).

    `max_slack` [m] is the largest excess of d over the corridor before its first blocked knot; OPTIMAL needs
    it ≤ SLACK_TOL, SLACKED ≤ ᾱ. `stop_s` [m] is where the path may be driven to: the corridor's first blocked
    knot (a converged solve there is BLOCKED, whatever its slack), or for a FALLBACK the first knot where its
    path leaves the corridor, whichever comes first; None when neither.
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
    config: OptimizerConfig

    def solve(self, problem: PathProblem) -> FrenetSolution: ...


# -- the numbers of one call, shared by every solver of this NLP ----------------------------
@dataclass(frozen=True)
class NlpData:
    """Per-call values of the NLP, per-knot arrays of length n (entries at k = 0 unused) [m, rad].

    `open_knots` = k_b, the first blocked knot (n when the corridor is open): knots 1..k_b−1 carry the
    corridor and the state costs, the tail from k_b on has `d_lb`/`d_ub` = ∓inf, `centre` 0 and `w_open` 0;
    `u_lo`/`u_hi` (n−1) are the bounds on u_k from u_k + ū_k ∈ [u_min, u_max]; `curv_psi` (n−2, knots 1..n−2) is ψ̄m_k [rad]
    and `curv_kappa` κ_lim [1/m] of the curvature rows; `risk_d`/`risk_w` are (M, n) with zeros where a row has no
    value (and in the tail); `prev_d`/`prev_w` the previous path on this grid and where it covers the open
    knots; `guess_*` the initial point.
    """

    s: Array
    d0: float
    phi0: float
    d_lb: Array
    d_ub: Array
    centre: Array
    w_open: Array
    u_bar: Array
    u_lo: Array
    u_hi: Array
    curv_psi: Array
    curv_kappa: float
    risk_d: Array
    risk_w: Array
    prev_d: Array
    prev_w: Array
    guess_d: Array
    guess_phi: Array
    guess_u: Array
    blocked_knots: int
    open_knots: int
    n_risk: int = 0  # rows of risk_d/risk_w in use


def nearest_risk_rows(risk_d: Array, s: Array, ego: EgoFrenet, m: int) -> Array:
    """The m rows of `risk_d` (NaN = no value) whose nearest valued knot is closest to the ego."""
    valued = np.isfinite(risk_d)
    rows = risk_d[valued.any(axis=1)]
    if len(rows) <= m:
        return rows
    dist = np.hypot(s[None, :] - ego.s, np.nan_to_num(rows, nan=np.inf) - ego.d)
    return rows[np.argsort(dist.min(axis=1), kind="stable")[:m]]


def resample_path(path: Path, s: Array) -> tuple[Array, Array, Array]:
    """Previous d, φ at knots s and u at s[:-1], held constant beyond its ends."""
    u_s = path.s[: len(path.u)]
    u = np.interp(s[:-1], u_s, path.u) if len(path.u) else np.zeros(len(s) - 1)
    return np.interp(s, path.s, path.d), np.interp(s, path.s, path.phi), u


def usable_path(path: Path | None) -> TypeGuard[Path]:
    """Whether `path` can warm-start a solve or be a fallback: at least two knots, all finite, s increasing."""
    if path is None or len(path.s) < 2:
        return False
    finite = np.isfinite(path.s).all() and np.isfinite(path.d).all() and np.isfinite(path.phi).all()
    return bool(finite and np.isfinite(path.u).all() and (np.diff(path.s) > 0).all())


def open_knots(corridor: Corridor) -> int:
    """k_b: the index of the corridor's first blocked knot, at least 1 (knot 0 is the ego); len(s) when open."""
    idx = np.flatnonzero(np.asarray(corridor.blocked, dtype=bool))
    return len(corridor.s) if idx.size == 0 else max(int(idx[0]), 1)


def curvature_limit(ego: Vehicle, config: OptimizerConfig) -> float:
    """κ_lim [1/m], the curvature rows' bound: kappa_margin of the way from the vehicle's max_curvature κ_max
    down to the model's own steady turn at full steering, sin(u_max)/ℓr (always below κ_max), so a steady turn
    at full steering keeps within the rows and every path within κ_max."""
    steady = math.sin(ego.u_max) / ego.lr
    return ego.max_curvature - config.kappa_margin * max(ego.max_curvature - steady, 0.0)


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

    k_b = open_knots(c)
    tail = np.arange(n) >= k_b
    d_lb = np.where(tail, -np.inf, d_lb_in)
    d_ub = np.where(tail, np.inf, d_ub_in)
    u_bar = np.arctan(ego.lr / ds * dpsi)
    # Bounded away from the singularity |φ + u| = π/2 given |φ| ≤ φ_max.
    u_abs = np.pi / 2 - config.phi_max - _SINGULARITY_MARGIN
    u_hi = np.clip(ego.u_max - u_bar, -u_abs, u_abs)
    u_lo = np.minimum(np.clip(-ego.u_max - u_bar, -u_abs, u_abs), u_hi)

    rows = nearest_risk_rows(np.where(tail, np.nan, risk), s, e, config.max_risk_terms)
    risk_d = np.zeros((config.max_risk_terms, n))
    risk_w = np.zeros((config.max_risk_terms, n))
    valued = np.isfinite(rows)
    risk_w[: len(rows)] = valued
    risk_d[: len(rows)] = np.where(valued, rows, 0.0)

    prev = problem.previous if usable_path(problem.previous) else None
    if prev is not None:
        prev_d, guess_phi, guess_u = resample_path(prev, s)
        prev_w = ((s >= prev.s[0]) & (s <= prev.s[-1]) & ~tail).astype(float)
        guess_d = prev_d.copy()
        guess_d[0] = e.d
    else:
        prev_d, prev_w = np.zeros(n), np.zeros(n)
    start = problem.start
    cold = given = False
    if (start is not None and len(start.d) == n and len(start.u) == n - 1
            and np.isfinite(start.d).all() and np.isfinite(start.u).all()):
        given = True
        guess_d, guess_phi, guess_u = start.d.copy(), start.phi.copy(), start.u.copy()
        guess_d[0] = e.d
    elif prev is None:
        cold = True  # below: straight along the ego heading, kept in the corridor
        guess_d, guess_phi, guess_u = np.zeros(n), np.zeros(n), np.zeros(n - 1)
    data = NlpData(
        s=s,
        d0=float(e.d),
        phi0=float(e.phi),
        d_lb=d_lb,
        d_ub=d_ub,
        centre=np.where(tail, 0.0, 0.5 * (d_lb_in + d_ub_in)),
        w_open=(~tail).astype(float),
        u_bar=u_bar,
        u_lo=u_lo,
        u_hi=u_hi,
        curv_psi=0.5 * (dpsi[:-1] + dpsi[1:]),
        curv_kappa=curvature_limit(ego, config),
        risk_d=risk_d,
        risk_w=risk_w,
        prev_d=prev_d,
        prev_w=prev_w,
        guess_d=guess_d,
        guess_phi=np.clip(guess_phi, -config.phi_max, config.phi_max),
        guess_u=np.clip(guess_u, u_lo, u_hi),
        blocked_knots=int(np.count_nonzero(c.blocked)),
        open_knots=k_b,
        n_risk=len(rows),
    )
    if given:
        return data
    # The guess a solve starts from: the previous path (or, with none, the line along the ego heading) clipped into
    # the corridor and tracked from the ego's own state (`tracked`), so that it satisfies the model rows. The
    # previous path's own u and φ, resampled onto knots that moved on by the ego's progress and started from
    # where the ego is rather than where the path put it, do not; from such a start (one leaving a corridor that
    # moved or narrowed, most of all) the first QPs swing the inputs from box to box.
    line = e.d + np.tan(np.clip(e.phi, -config.phi_max, config.phi_max)) * (s - s[0]) if cold else guess_d
    u, d, phi = tracked(float(e.d), float(e.phi), np.clip(line, d_lb, d_ub), data, ego, config, ds)
    return replace(data, guess_d=d, guess_phi=np.clip(phi, -config.phi_max, config.phi_max), guess_u=u)


def rollout(d0: float, phi0: float, u: Array, ds: float, lr: float) -> tuple[Array, Array]:
    """d, φ at the n knots the model reaches from (d0, φ0) with the inputs u (n−1) [m, rad]."""
    n = len(u) + 1
    d, phi = [0.0] * n, [0.0] * n
    d[0] = dk = float(d0)
    phi[0] = pk = float(phi0)
    a, tan, cos = ds / lr, math.tan, math.cos
    sin_u = np.sin(u).tolist()
    for k, uk in enumerate(np.asarray(u, dtype=float).tolist()):  # a recurrence: plain floats are fastest
        h = pk + uk
        dk += tan(h) * ds
        pk += a * sin_u[k] / cos(h)
        d[k + 1], phi[k + 1] = dk, pk
    return np.array(d), np.array(phi)


def tracked(d0: float, phi0: float, target: Array, data: NlpData, ego: Vehicle, config: OptimizerConfig,
            ds: float) -> tuple[Array, Array, Array]:
    """(u, d, φ): the model driven from (d0, φ0) along `target` d (n knots) [m] by pure pursuit — each segment
    aimed at the target `lookahead` ≈ two wheelbases ahead, within the u boxes, nine tenths of the curvature
    rows' allowance (their straight-road form) and |h| ≤ φ_max. A start the SQP only refines: it satisfies the
    model rows, where a target's jumps (a guess clipped into the corridor, pushed clear of a risk row) with
    u = 0 would leave them far from holding, and the first steps would swing the inputs from box to box."""
    n = len(target)
    lookahead = max(2, round(2.0 * ego.wheelbase / ds))
    turn = 0.9 * data.curv_kappa * ds
    phi_max, step = config.phi_max, ds / ego.lr
    goal, psi_mid = [float(v) for v in target], [0.0] + [float(v) for v in data.curv_psi]
    u_lo, u_hi = data.u_lo.tolist(), data.u_hi.tolist()
    u, d, phi = [0.0] * (n - 1), [float(d0)] + [0.0] * (n - 1), [float(phi0)] + [0.0] * (n - 1)
    h_prev = float(phi0)
    for k in range(n - 1):
        j = min(k + lookahead, n - 1)
        h = min(max(math.atan2(goal[j] - d[k], (j - k) * ds), -phi_max), phi_max)
        if k >= 1:  # the polyline's turn at knot k: (h_k − h_{k−1}) + ψ̄m_k within ±κ_lim·Δs
            h = min(max(h, h_prev - turn - psi_mid[k]), h_prev + turn - psi_mid[k])
        uk = min(max(h - phi[k], u_lo[k]), u_hi[k])
        h = phi[k] + uk
        u[k] = uk
        d[k + 1] = d[k] + math.tan(h) * ds
        phi[k + 1] = phi[k] + step * math.sin(uk) / math.cos(h)
        h_prev = h
    return np.array(u), np.array(d), np.array(phi)

