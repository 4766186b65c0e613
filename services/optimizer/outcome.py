"""What a Path Optimizer solve's answer is: the status a converged solve has earned (`honest_status`), the safe
path when a solve fails (`fallback_solution`), and the PathSolver contract around a solver's own solve
(`guarded_solve`: it never raises). Shared by every solver of the NLP (services/optimizer/problem.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from common.model import Array, Corridor, PathStatus
from services.optimizer.problem import (
    SLACK_TOL,
    FrenetSolution,
    NlpData,
    PathProblem,
    PathSolver,
    ProblemError,
    nlp_data,
    open_knots,
    resample_path,
    usable_path,
)


def corridor_excess(corridor: Corridor, d: Array) -> Array:
    """How far d leaves the corridor at each knot before the first blocked one [m] (≤ 0 inside; 0 at knot 0 and
    from the first blocked knot on, where the car never drives)."""
    k_b = open_knots(corridor)
    excess = np.zeros(len(corridor.s))
    lb, ub = np.asarray(corridor.d_lb, dtype=float), np.asarray(corridor.d_ub, dtype=float)
    excess[1:k_b] = np.maximum(lb[1:k_b] - d[1:k_b], d[1:k_b] - ub[1:k_b])
    return excess


def first_left_s(corridor: Corridor, d: Array, tolerance: float) -> float | None:
    """s of the first knot where d leaves the corridor by more than `tolerance` [m], before the first blocked
    knot; None when it does not."""
    out = np.flatnonzero(corridor_excess(corridor, d) > tolerance)
    return None if out.size == 0 else float(corridor.s[out[0]])


def earliest(*stops: float | None) -> float | None:
    """The smallest of the given stops [m], None when there is none."""
    known = [v for v in stops if v is not None]
    return min(known) if known else None


def fallback_solution(
    problem: PathProblem, solver: str, message: str, iterations: int = 0, solve_ms: float = 0.0,
    alpha_max: float = 0.0, candidate: tuple[Array, Array, Array] | None = None,
) -> FrenetSolution:
    """The safe path when a solve fails: of `candidate` (d, φ, u: a solver's last iterate, driven through the
    model) and the previous path resampled onto the new knots, the one that stays in the corridor (within
    `alpha_max` [m]) the furthest; with neither, the lane held at the ego's d (φ = u = 0), parallel to the
    reference. `stop_s` is the first blocked knot or where the path leaves the corridor, whichever comes first:
    the car is not driven past it. Always finite."""
    c = problem.corridor
    s = np.asarray(c.s, dtype=float)
    n = len(s)
    well_formed = n >= 2 and bool(np.all(np.isfinite(s))) and np.shape(c.blocked) == (n,) \
        and np.shape(c.d_lb) == np.shape(c.d_ub) == (n,)
    if not well_formed:
        # No usable knots: a 1 m grid from the ego so the result is still a well-formed path.
        s0 = problem.ego.s if np.isfinite(problem.ego.s) else 0.0
        n = max(n, 2)
        s = s0 + np.arange(n, dtype=float)
    options: list[tuple[str, Array, Array, Array]] = []
    if candidate is not None and well_formed and all(len(a) == m and np.all(np.isfinite(a))
                                                     for a, m in zip(candidate, (n, n, n - 1))):
        options.append(("; fallback: last iterate", *candidate))
    if usable_path(problem.previous):
        options.append(("; fallback: previous path", *resample_path(problem.previous, s)))
    if not options:
        d_hat = problem.ego.d if np.isfinite(problem.ego.d) else 0.0
        options.append(("; fallback: lane held at the ego's d", np.full(n, d_hat), np.zeros(n), np.zeros(n - 1)))
    tolerance = max(alpha_max, SLACK_TOL)

    def reach(option: tuple[str, Array, Array, Array]) -> float:
        left = first_left_s(c, option[1], tolerance) if well_formed else None
        return math.inf if left is None else left

    note, d, phi, u = max(options, key=reach)  # the first of equals: the newer plan
    blocked_s = c.first_blocked_s if well_formed else None
    left_s = first_left_s(c, d, tolerance) if well_formed else None
    if left_s is not None:
        note += f", leaves the corridor at s = {left_s:.2f} m"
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
        message=message + note,
        stop_s=earliest(blocked_s, left_s),
    )


def guarded_solve(
    solver: PathSolver, problem: PathProblem, solve: Callable[[PathProblem, NlpData], FrenetSolution],
) -> FrenetSolution:
    """`solve(problem, data)` behind the PathSolver contract: a problem the NLP cannot take or
    any exception inside the solver becomes a FALLBACK solution with the reason."""
    alpha_max = solver.config.alpha_max
    try:
        data = nlp_data(problem, solver.config, solver.ego, solver.n, solver.ds)
    except ProblemError as err:
        return fallback_solution(problem, solver.name, f"rejected: {err}", alpha_max=alpha_max)
    try:
        solution = solve(problem, data)
    except Exception as err:  # noqa: BLE001 — a solver failure must never leave the core
        return fallback_solution(problem, solver.name, f"solver error: {type(err).__name__}: {err}",
                                 alpha_max=alpha_max)
    if solution.status is not PathStatus.FALLBACK and not all(
        np.all(np.isfinite(a)) for a in (solution.d, solution.phi, solution.u)
    ):
        return fallback_solution(problem, solver.name, "solver returned a non-finite path", alpha_max=alpha_max)
    return honest_status(problem, solution, alpha_max)


def honest_status(problem: PathProblem, solution: FrenetSolution, alpha_max: float) -> FrenetSolution:
    """The status a converged solve (OPTIMAL from its solver) has earned, and the stop of every solution.

    Up to the first blocked knot (the knots past it constrain nothing, `NlpData`) the path's excess over the
    corridor is its `max_slack`: OPTIMAL within SLACK_TOL, SLACKED within ᾱ = `alpha_max` [m]; where it needs
    more (an infeasible corridor: the elastic NLP still has a solution, the one that leaves the corridor
    least) it is a FALLBACK stopped before the first such knot. On a corridor blocked anywhere it is BLOCKED at
    the first blocked knot, never OPTIMAL or SLACKED through it. A FALLBACK keeps its own stop_s."""
    if solution.status is PathStatus.FALLBACK:
        return solution
    c = problem.corridor
    excess = corridor_excess(c, solution.d)
    max_slack = float(max(excess.max(initial=0.0), 0.0))
    stop_s = c.first_blocked_s
    left_s = first_left_s(c, solution.d, alpha_max + 1e-9)
    if left_s is not None:
        note = f"leaves the corridor by {max_slack:.2g} m at s = {left_s:.2f} m (> ᾱ = {alpha_max:g} m): infeasible"
        return replace(solution, status=PathStatus.FALLBACK, max_slack=max_slack, stop_s=earliest(stop_s, left_s),
                       message=f"{solution.message}; {note}")
    status = PathStatus.OPTIMAL if max_slack <= SLACK_TOL else PathStatus.SLACKED
    if stop_s is None:
        return replace(solution, status=status, max_slack=max_slack)
    note = f"blocked at s = {stop_s:.2f} m, slack {max_slack:.2g} m before it"
    return replace(solution, status=PathStatus.BLOCKED, max_slack=max_slack, stop_s=stop_s,
                   message=f"{solution.message}; {note}")
