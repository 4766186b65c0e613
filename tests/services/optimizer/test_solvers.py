"""The solvers by name and the one the stage deploys (services/optimizer/solvers.py): the SQP by default with the
IPOPT backup, which gets its turn only with half of the call's budget left."""

from __future__ import annotations

from pathlib import Path as FilePath

import numpy as np
import pytest

from common.model import Corridor, EgoFrenet, PathStatus
from common.scenario import Vehicle, load_scenario
from composition.pipeline import Planner
from services.optimizer.config import OptimizerConfig
from services.optimizer.ipopt import IpoptPathSolver
from services.optimizer.outcome import fallback_solution
from services.optimizer.problem import FrenetSolution, PathProblem
from services.optimizer.solvers import IPOPT_NO_CPU_LIMIT, SOLVERS, BackedUpPathSolver, make_solver
from services.optimizer.sqp.solver import SqpPathSolver

SCENARIOS = FilePath(__file__).resolve().parents[3] / "scenarios"
CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
N, DS = 100, 1.0
S = np.arange(N) * DS


def parked_car() -> Corridor:
    lb, ub = np.where((S >= 20.0) & (S <= 35.0), 1.2, -0.8), np.full(N, 4.25)
    return Corridor(s=S.copy(), d_lb=lb, d_ub=ub, blocked=lb > ub)


def test_fast_solver_is_the_default():
    assert OptimizerConfig().solver == "sqp"
    default = make_solver(OptimizerConfig(), CAR, N, DS)
    assert isinstance(default, BackedUpPathSolver)
    assert isinstance(default.primary, SqpPathSolver) and isinstance(default.backup, IpoptPathSolver)
    assert isinstance(make_solver(OptimizerConfig(backup_solver="none"), CAR, N, DS), SqpPathSolver)
    assert isinstance(make_solver(OptimizerConfig(solver="ipopt"), CAR, N, DS), IpoptPathSolver)
    sc = load_scenario(SCENARIOS / "paper_comparative.json")
    assert Planner.for_scenario(sc).solver.name == "sqp"
    assert set(SOLVERS) >= {"ipopt", "sqp"}
    with pytest.raises(ValueError):
        SqpPathSolver(OptimizerConfig(q_u=0.0, lambda_curve=0.0), CAR, N, DS)


class _FailingSolver:
    """A primary that always fails, as the SQP does when its budget is spent (`spend`: units it uses)."""

    name = "sqp"

    def __init__(self, ego: Vehicle, n: int, ds: float, spend: int = 0):
        self.ego, self.n, self.ds, self.config = ego, n, ds, OptimizerConfig()
        self.calls, self.spend = 0, spend

    def solve(self, problem: PathProblem) -> FrenetSolution:
        self.calls += 1
        assert problem.budget is not None  # the chain's, shared with the backup's turn
        problem.budget.spend(self.spend)
        return fallback_solution(problem, self.name, "sqp: work budget (40 units) spent after 9 iterations")


def test_a_failed_primary_solve_is_retried_with_the_backup():
    primary = _FailingSolver(CAR, N, DS)
    chain = BackedUpPathSolver(primary, IpoptPathSolver(OptimizerConfig(), CAR, N, DS))
    sol = chain.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert primary.calls == 1
    assert sol.status is PathStatus.OPTIMAL and sol.solver == "ipopt"
    assert "sqp failed (sqp: work budget" in sol.message


def test_a_primary_that_spent_more_than_half_its_budget_gets_no_backup():
    work = OptimizerConfig().work_budget
    primary, backup = _FailingSolver(CAR, N, DS, spend=work // 2 + 1), _FailingSolver(CAR, N, DS)
    sol = BackedUpPathSolver(primary, backup).solve(
        PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and primary.calls == 1 and backup.calls == 0
    half = _FailingSolver(CAR, N, DS, spend=work // 2)
    BackedUpPathSolver(half, backup).solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(),
                                                            np.zeros(N - 1)))
    assert backup.calls == 1  # half of it spent: the other half is the backup's


def test_a_backup_that_fails_too_returns_the_primary_fallback():
    primary, backup = _FailingSolver(CAR, N, DS), _FailingSolver(CAR, N, DS)
    sol = BackedUpPathSolver(primary, backup).solve(
        PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and backup.calls == 1


def test_the_backup_is_bounded_by_its_iterations_not_a_clock():
    config = OptimizerConfig(backup_max_iter=7)
    chain = make_solver(config, CAR, N, DS)
    assert isinstance(chain, BackedUpPathSolver) and isinstance(chain.backup, IpoptPathSolver)
    assert chain.backup.config.max_iter == 7 and chain.backup.config.max_cpu_time == IPOPT_NO_CPU_LIMIT
    assert chain.primary.config is config  # the primary keeps the config as given
    with pytest.raises(ValueError, match="unknown path solver 'osqp'"):
        make_solver(config.model_copy(update={"solver": "osqp"}), CAR, N, DS)
