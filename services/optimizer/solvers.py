"""The Path Optimizer's solvers by name (`SOLVERS`), and the one the stage deploys (`make_solver`): the configured
solver with its backup (`BackedUpPathSolver`), each warmed up once. Above the solvers (services/optimizer/ipopt.py,
services/optimizer/sqp/) and the problem they share (services/optimizer/problem.py)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from common.model import Corridor, EgoFrenet, PathStatus
from common.scenario import Vehicle
from services.optimizer.budget import Budget
from services.optimizer.config import OptimizerConfig
from services.optimizer.ipopt import IpoptPathSolver
from services.optimizer.problem import FrenetSolution, PathProblem, PathSolver
from services.optimizer.sqp.solver import SqpPathSolver


class BackedUpPathSolver:
    """`primary`, and `backup` on the same problem, started from the primary's last iterate, when the primary
    fails (FALLBACK) with at least half of the call's budget left (`Budget.half_left`): a solve the SQP gives up
    on early (a singular KKT matrix, its iteration cap) costs at most one bounded backup call (its iteration
    limit `backup_max_iter`, sized to the other half), not a cycle on the previous path — and never a second
    solve of a spent budget. The result names the solver that produced it."""

    def __init__(self, primary: PathSolver, backup: PathSolver):
        self.primary, self.backup = primary, backup
        self.name, self.ego, self.n, self.ds, self.config = primary.name, primary.ego, primary.n, primary.ds, primary.config

    def solve(self, problem: PathProblem) -> FrenetSolution:
        budget = Budget.for_call(self.config) if problem.budget is None else problem.budget
        problem = replace(problem, budget=budget)
        first = self.primary.solve(problem)
        if first.status is not PathStatus.FALLBACK or not budget.half_left():
            return first
        second = self.backup.solve(replace(problem, start=first))
        if second.status is PathStatus.FALLBACK:
            return first
        return replace(second, solve_ms=first.solve_ms + second.solve_ms,
                       message=f"{self.primary.name} failed ({first.message}); {second.solver}: {second.message}")


IPOPT_NO_CPU_LIMIT = 1e6
"""IPOPT's default max_cpu_time [s]: a backup is bounded by its iterations, never by a machine-dependent clock."""

SolverFactory = Callable[[OptimizerConfig, Vehicle, int, float], PathSolver]
SOLVERS: dict[str, SolverFactory] = {"ipopt": IpoptPathSolver, "sqp": SqpPathSolver}
"""PathSolver factories by `OptimizerConfig.solver` name."""


def make_solver(config: OptimizerConfig, ego: Vehicle, n: int, ds: float) -> PathSolver:
    """The solver `config.solver` for n knots Δs [m] apart (builds its NLP once), with its backup; each has
    solved one problem, so the first cycle's call pays no first-call costs."""
    try:
        factory = SOLVERS[config.solver]
    except KeyError:
        raise ValueError(f"unknown path solver {config.solver!r}; known: {sorted(SOLVERS)}") from None
    solver = factory(config, ego, n, ds)
    if config.backup_solver not in ("none", config.solver):
        # the backup's own limit, deterministic: an iteration count (no CPU-time limit, IPOPT's default)
        bounded = config.model_copy(update={"max_iter": config.backup_max_iter, "max_cpu_time": IPOPT_NO_CPU_LIMIT})
        solver = BackedUpPathSolver(solver, SOLVERS[config.backup_solver](bounded, ego, n, ds))
        warm_up(solver.backup)
    warm_up(solver)
    return solver


def warm_up(solver: PathSolver) -> None:
    """One solve of a straight open corridor: the first call into numpy's, LAPACK's and IPOPT's code pays for
    their lazy set-up (tens of milliseconds), which is the build's cost, not a cycle's."""
    s = np.arange(solver.n, dtype=float) * solver.ds
    width = solver.ego.width
    corridor = Corridor(s=s, d_lb=np.full(solver.n, -width), d_ub=np.full(solver.n, width),
                        blocked=np.zeros(solver.n, dtype=bool))
    solver.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 1.0), corridor, np.zeros(solver.n - 1)))
