"""The fast PO solver (services/optimizer/sqp/solver.py, banded SQP) against the IPOPT reference: the same NLP,
the same paths; its failures are FALLBACKs."""

from __future__ import annotations

from pathlib import Path as FilePath

import numpy as np
import pytest

from common.frenet import ReferencePath
from common.model import Corridor, EgoFrenet, PathStatus
from common.scenario import Vehicle, load_scenario
from composition.pipeline import PlannerConfig
from services.optimizer.config import OptimizerConfig
from services.optimizer.core import to_map
from services.optimizer.ipopt import IpoptPathSolver
from services.optimizer.problem import SLACK_TOL, PathProblem
from services.optimizer.sqp.solver import SqpPathSolver

SCENARIOS = FilePath(__file__).resolve().parents[4] / "scenarios"
CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROOMY = OptimizerConfig(work_budget=10**6)  # what is compared is the solution: the work budget out of the way
N, DS = 100, 1.0
S = np.arange(N) * DS
SAME_PATH = 1e-3  # [m] the acceptance bound on |Δd| against IPOPT


@pytest.fixture(scope="module")
def pair() -> tuple[IpoptPathSolver, SqpPathSolver]:
    return IpoptPathSolver(OptimizerConfig(), CAR, N, DS), SqpPathSolver(ROOMY, CAR, N, DS)


def corridor(lb, ub, s=S) -> Corridor:
    lb, ub = np.broadcast_to(np.asarray(lb, dtype=float), s.shape), np.broadcast_to(np.asarray(ub, dtype=float), s.shape)
    return Corridor(s=np.asarray(s, dtype=float), d_lb=lb.copy(), d_ub=ub.copy(), blocked=lb > ub)


def parked_car(s=S, lift=1.2) -> Corridor:
    return corridor(np.where((s >= 20.0) & (s <= 35.0), lift, -0.8), 4.25, s)


def assert_same(ref, fast, tol=SAME_PATH, knots: int | None = None):
    """The same status, cost and path (on the first `knots`: past a stop the path is free, its steering cost flat)."""
    assert ref.status is not PathStatus.FALLBACK, ref.message
    assert fast.status is ref.status, (fast.message, ref.message)
    k = len(ref.d) if knots is None else knots
    assert np.max(np.abs(fast.d[:k] - ref.d[:k])) <= tol
    assert np.max(np.abs(fast.phi[:k] - ref.phi[:k])) <= tol
    assert np.max(np.abs(fast.u[: k - 1] - ref.u[: k - 1])) <= tol
    # IPOPT's slack sits a barrier's width above the best α* = max(0, d_lb − d, d − d_ub).
    assert fast.cost == pytest.approx(ref.cost, rel=1e-4, abs=1e-6)
    assert fast.cost <= ref.cost * (1 + 1e-5) + 1e-6
    assert fast.solver == "sqp" and fast.iterations >= 1


def rollout(d0, phi0, u, ds, lr):
    d, phi = [d0], [phi0]
    for uk in u:
        d.append(d[-1] + np.tan(phi[-1] + uk) * ds)
        phi.append(phi[-1] + ds / lr * np.sin(uk) / np.cos(phi[-1] + uk))
    return np.array(d), np.array(phi)


# -- fixed cases: the IPOPT path ---------------------------------------------------------------
@pytest.mark.parametrize(
    "ego",
    [EgoFrenet(0.0, 0.0, 0.0, 5.0), EgoFrenet(0.0, 0.3, 0.05, 5.0), EgoFrenet(0.0, -0.5, -0.1, 5.0)],
)
def test_parked_car_same_path_as_ipopt(pair, ego):
    ipopt, sqp = pair
    problem = PathProblem(ego, parked_car(), np.zeros(N - 1))
    ref, fast = ipopt.solve(problem), sqp.solve(problem)
    assert_same(ref, fast)
    assert fast.status is PathStatus.OPTIMAL and fast.max_slack <= SLACK_TOL
    d, phi = rollout(ego.d, ego.phi, fast.u, DS, CAR.lr)  # the model holds along it
    np.testing.assert_allclose(d, fast.d, atol=1e-6)
    np.testing.assert_allclose(phi, fast.phi, atol=1e-6)


def test_curvature_limit_active_same_path():
    # Weak steering: the curve itself nearly uses u_max, so the u box is active.
    sc = load_scenario(SCENARIOS / "curved_road.json")
    shape = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.12)
    ref_path = ReferencePath(sc.reference_path.waypoints)
    s = 10.0 + S
    problem = PathProblem(EgoFrenet(10.0, 0.0, 0.0, 4.0), corridor(np.where((s >= 47) & (s <= 57), 1.5, -1.0), 4.25, s),
                          ref_path.heading_changes(s))
    ref = IpoptPathSolver(OptimizerConfig(), shape, N, DS).solve(problem)
    fast = SqpPathSolver(ROOMY, shape, N, DS).solve(problem)
    assert_same(ref, fast)
    u_bar = np.arctan(shape.lr / DS * ref_path.heading_changes(s))
    assert np.max(np.abs(fast.u + u_bar)) <= shape.u_max + 1e-9
    assert np.max(np.abs(fast.u + u_bar)) >= shape.u_max - 1e-4  # the limit binds


def test_blocked_span_planned_to_its_stop_like_ipopt(pair):
    ipopt, sqp = pair
    lb, ub = np.full(N, -0.8), np.full(N, 4.25)
    span = (S >= 40.0) & (S < 50.0)
    lb[span], ub[span] = 2.5, -0.5
    problem = PathProblem(EgoFrenet(0.0, 0.3, 0.05, 5.0), corridor(lb, ub), np.zeros(N - 1))
    ref, fast = ipopt.solve(problem), sqp.solve(problem)
    assert_same(ref, fast, knots=40)
    assert fast.status is PathStatus.BLOCKED and fast.stop_s == 40.0 and fast.max_slack <= SLACK_TOL
    assert "blocked" in fast.message and "knots past it free" in fast.message
    assert fast.iterations <= 4  # as short a solve as an open corridor's


def test_risk_rows_same_path(pair):
    ipopt, sqp = pair
    risk = np.full((3, N), np.nan)
    risk[0, 20:60] = 0.5  # an oncoming car's prediction
    risk[1, 30:45] = 1.8
    risk[2, 70:90] = -0.3
    problem = PathProblem(EgoFrenet(0.0, 0.2, 0.0, 5.0), corridor(-0.8, 4.25), np.zeros(N - 1), risk_d=risk)
    ref, fast = ipopt.solve(problem), sqp.solve(problem)
    assert_same(ref, fast)
    assert np.max(np.abs(fast.d)) > 0.1  # the risk terms did move the path


def test_warm_start_from_shifted_previous_same_path(pair):
    ipopt, sqp = pair
    first = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    previous = to_map(first.s, first.d, first.phi, first.u, ReferencePath([[0.0, 0.0], [300.0, 0.0]]))
    s2 = S + 0.6
    ego2 = EgoFrenet(0.6, float(np.interp(0.6, S, first.d)), float(np.interp(0.6, S, first.phi)), 6.0)
    problem = PathProblem(ego2, parked_car(s2, lift=1.4), np.zeros(N - 1), previous=previous)
    ref, fast = ipopt.solve(problem), sqp.solve(problem)
    assert_same(ref, fast)
    assert fast.iterations <= 6  # the warm start is close


def test_scaled_car_same_path():
    k = 0.1
    cfg = ROOMY.scaled(k)
    car = Vehicle(length=k * 4.5, width=k * 1.8, lf=k * 1.1, lr=k * 1.7, max_steer=0.6)
    big = parked_car()
    problem = PathProblem(EgoFrenet(0.0, k * 0.2, 0.0, 0.5), corridor(k * big.d_lb, k * big.d_ub, k * S), np.zeros(N - 1))
    ref = IpoptPathSolver(cfg, car, N, k * DS).solve(problem)
    fast = SqpPathSolver(cfg, car, N, k * DS).solve(problem)
    assert_same(ref, fast, tol=k * SAME_PATH)


def test_planner_corridors_same_path():
    """Corridors of a running planner on randomized paper_comparative scenarios (as the bench builds them)."""
    from bench.optimizer import make_cases

    sc = load_scenario(SCENARIOS / "paper_comparative.json")
    cases = make_cases(sc, 4, N, seed=3)
    config = PlannerConfig.for_vehicle(sc.ego.vehicle).optimizer.model_copy(update={"work_budget": 10**6})
    shape = sc.ego.vehicle
    ipopt, sqp = IpoptPathSolver(config, shape, N, DS), SqpPathSolver(config, shape, N, DS)
    for case in cases:
        assert case.problem.previous is not None
        for problem in (case.problem, case.cold):
            assert_same(ipopt.solve(problem), sqp.solve(problem))


# -- failures → FALLBACK -----------------------------------------------------------------------------
def test_unreachable_corridor_is_a_fallback_stopped_where_it_leaves_the_corridor(pair):
    ipopt, sqp = pair
    # d_1 ≥ 3 − ᾱ cannot be reached from d_0 = 0 in 1 m: the elastic NLP's path heads for the corridor as hard
    # as the car can, and is driven no further than knot 1, where it is out of the corridor by more than ᾱ
    problem = PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(3.0, 4.25), np.zeros(N - 1))
    ref, sol = ipopt.solve(problem), sqp.solve(problem)
    assert sol.status is ref.status is PathStatus.FALLBACK and sol.message.startswith("converged")
    assert sol.stop_s == ref.stop_s == 1.0 and "leaves the corridor" in sol.message
    assert sol.cost <= ref.cost * (1 + 1e-6)
    d, _phi = rollout(0.0, 0.0, sol.u, DS, CAR.lr)
    np.testing.assert_allclose(d, sol.d, atol=1e-6)  # a path the car can drive, in the corridor from s = 5 m on
    assert np.all(sol.d[5:] >= 3.0 - 1e-4)


def test_non_finite_input_falls_back(pair):
    _, sqp = pair
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, float("nan"), 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and "non-finite" in sol.message


def test_iteration_limit_falls_back():
    sqp = SqpPathSolver(OptimizerConfig(max_iter=1), CAR, N, DS)
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and "no convergence after 1 iterations" in sol.message


def test_solver_error_falls_back_to_previous(pair, monkeypatch):
    _, sqp = pair
    good = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    previous = to_map(good.s, good.d, good.phi, good.u, ReferencePath([[0.0, 0.0], [300.0, 0.0]]))

    def broken(*_):
        raise FloatingPointError("factorisation exploded")

    monkeypatch.setattr(sqp.qp, "solve", broken)
    sol = sqp.solve(PathProblem(EgoFrenet(1.0, 0.0, 0.0, 5.0), parked_car(S + 1.0), np.zeros(N - 1), previous=previous))
    assert sol.status is PathStatus.FALLBACK
    assert "factorisation exploded" in sol.message and "previous path" in sol.message
    np.testing.assert_allclose(sol.d[:-2], np.interp(S + 1.0, good.s, good.d)[:-2])


def test_singular_kkt_falls_back(pair, monkeypatch):
    _, sqp = pair
    monkeypatch.setattr(sqp.qp, "solve", lambda *_: None)
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car(), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and "singular" in sol.message


def test_size_mismatch_is_rejected(pair):
    _, sqp = pair
    s = np.arange(50) * DS
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(-1.0, 1.0, s), np.zeros(49)))
    assert sol.status is PathStatus.FALLBACK and "n=100" in sol.message


# -- a pure function of the problem ----------------------------------------------------------------
def test_solve_is_a_pure_function_of_the_problem(pair):
    _, sqp = pair
    problem = PathProblem(EgoFrenet(0.0, 0.1, 0.0, 5.0), parked_car(), np.zeros(N - 1))
    first = sqp.solve(problem)
    sqp.solve(PathProblem(EgoFrenet(0.0, -0.4, 0.1, 5.0), corridor(-0.8, 4.25), np.zeros(N - 1)))
    again = sqp.solve(problem)
    np.testing.assert_array_equal(first.d, again.d)
    assert first.iterations == again.iterations
