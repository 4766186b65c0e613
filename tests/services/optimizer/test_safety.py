"""Issue 13 on the Path Optimizer: honest status on a blocked corridor, static risk obstacles held
at a hard clearance, the SQP's CPU-time limit and its risk-row minima against IPOPT."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.frenet import ReferencePath
from common.messages import Header, LocalPathMsg
from common.model import (
    Corridor,
    EgoFrenet,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObstacleKind,
    Partition,
    PathStatus,
    RoadLimits,
)
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.optimizer import core
from services.optimizer.config import OptimizerConfig
from services.optimizer.core import Budget, IpoptPathSolver, PathProblem, SqpPathSolver, plan_path
from services.optimizer.sqp.line_search import MAX_TRIAL_POINTS
from services.optimizer.sqp.qp import MAX_PASSES

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROOMY = OptimizerConfig(work_budget=10**6)  # what is compared is the solution: the work budget out of the way
N, DS = 100, 1.0
S = np.arange(N) * DS
STRAIGHT = ReferencePath([[0.0, 0.0], [300.0, 0.0]])
HALF_W, HALF_L = 1.0, 2.5  # the test obstacle's outline half-width and half-length [m]


@pytest.fixture(scope="module")
def pair() -> tuple[IpoptPathSolver, SqpPathSolver]:
    return IpoptPathSolver(OptimizerConfig(), CAR, N, DS), SqpPathSolver(ROOMY, CAR, N, DS)


def corridor(lb, ub, s=S, blocked=None) -> Corridor:
    lb = np.broadcast_to(np.asarray(lb, dtype=float), s.shape).copy()
    ub = np.broadcast_to(np.asarray(ub, dtype=float), s.shape).copy()
    return Corridor(s=s, d_lb=lb, d_ub=ub, blocked=(lb > ub) if blocked is None else blocked)


def parked(oid: str, s: float, d: float) -> FrenetObstacle:
    outline = np.array([[s - HALF_L, d - HALF_W], [s + HALF_L, d - HALF_W], [s + HALF_L, d + HALF_W],
                        [s - HALF_L, d + HALF_W]])
    return FrenetObstacle(id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=s, d=d, heading=0.0, speed=0.0,
                          vs=0.0, vd=0.0, outline=outline, points=outline, footprint=outline, dynamic=False)


def scene(static=(), road=(-1.7, 5.15)) -> FrenetScene:
    return FrenetScene(ego=EgoFrenet(0.0, 0.0, 0.0, 5.0), static=tuple(static), dynamic=(), grid=Grid(0.0, DS, N),
                       road=RoadLimits(*road))


def risk(*ids: str) -> Partition:
    return Partition(lower=(), upper=(), risk=ids, blocked=(), policy="risk")


def clearance(d: np.ndarray, ob: FrenetObstacle) -> np.ndarray:
    """Lateral gap [m] between the ego's side and the obstacle outline at the knots where the ego's
    footprint (±ℓ/2 along s) overlaps the outline's s-span; negative = the boxes overlap."""
    near = np.abs(S - ob.s) <= HALF_L + 0.5 * CAR.length
    return np.abs(d[near] - ob.d) - HALF_W - 0.5 * CAR.width


# -- honest status ---------------------------------------------------------------------------------
@pytest.mark.parametrize("which", [0, 1])
def test_blocked_corridor_is_blocked_with_stop_s(pair, which):
    lb, ub = np.full(N, -0.8), np.full(N, 4.25)
    span = (S >= 40.0) & (S < 50.0)
    lb[span], ub[span] = 2.5, -0.5
    sol = pair[which].solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(lb, ub), np.zeros(N - 1)))
    assert sol.status is PathStatus.BLOCKED and sol.stop_s == 40.0
    before = S < 40.0  # up to the stop the path is a drivable one: inside the corridor, no slack
    assert np.all(sol.d[before] >= lb[before] - 1e-6) and np.all(sol.d[before] <= ub[before] + 1e-6)
    assert np.all(np.isfinite(sol.d))


@pytest.mark.parametrize("which", [0, 1])
def test_blocked_flag_alone_is_never_optimal(pair, which):
    # A blocking obstacle marks knots blocked without closing d_lb ≤ d_ub: the solve is easy, the
    # status must still say the road is closed at s = 30.
    blocked = (S >= 30.0) & (S <= 36.0)
    sol = pair[which].solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(-0.8, 4.25, blocked=blocked),
                                        np.zeros(N - 1)))
    assert sol.status is PathStatus.BLOCKED and sol.stop_s == 30.0
    assert sol.max_slack <= core.SLACK_TOL


def test_open_corridor_has_no_stop(pair):
    sol = pair[1].solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(-0.8, 4.25), np.zeros(N - 1)))
    assert sol.status is PathStatus.OPTIMAL and sol.stop_s is None


def test_fallback_on_blocked_corridor_keeps_stop_s(pair):
    sqp = SqpPathSolver(OptimizerConfig(max_iter=1), CAR, N, DS)
    lb = np.where((S >= 20.0) & (S <= 30.0), 3.0, -0.8)
    ub = np.where((S >= 20.0) & (S <= 30.0), 1.0, 4.25)
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(lb, ub), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and sol.stop_s == 20.0


def test_blocked_result_travels_with_stop_s():
    cor = corridor(-0.8, 4.25, blocked=S >= 55.0)
    result = plan_path(SqpPathSolver(ROOMY, CAR, N, DS), scene(), risk(), cor, STRAIGHT)
    assert result.status is PathStatus.BLOCKED and result.stop_s == 55.0
    msg = LocalPathMsg.from_result(result, Header.for_cycle(3), stop_s=result.stop_s, governor="dg", epoch=0)
    back = LocalPathMsg.model_validate(msg.model_dump()).to_result()
    assert back.status is PathStatus.BLOCKED and back.stop_s == 55.0
    assert math.isclose(back.cost, result.cost)


# -- risk that is safe ------------------------------------------------------------------------------
@pytest.mark.parametrize("solver_name", ["sqp", "ipopt"])
@pytest.mark.parametrize("ob_d", [-0.4, 0.0, 0.2, 0.5])
def test_static_risk_obstacle_is_passed_with_clearance(solver_name, ob_d):
    # no backup: each solver on its own
    solver = core.make_solver(OptimizerConfig(solver=solver_name, backup_solver="none"), CAR, N, DS)
    car = parked("car", 30.0, ob_d)
    # A wide road: both sides fit (the risk policy's case), the path must take one of them.
    cor = corridor(-4.1, 4.1)
    sc = scene([car], road=(-5.0, 5.0))
    result = plan_path(solver, sc, risk("car"), cor, STRAIGHT, bounds_config=BoundsConfig())
    assert result.status is PathStatus.OPTIMAL, result.message
    gap = clearance(result.path.d, car)
    assert gap.min() >= -1e-4, gap.min()
    side = np.sign(result.path.d[np.abs(S - car.s) <= HALF_L] - car.d)
    assert np.all(side == side[0])  # one side along the whole car


def test_risk_row_alone_drives_through_the_car():
    # Why the hard clearance is needed: the capped centre-d penalty alone keeps the path in the car.
    solver = SqpPathSolver(ROOMY, CAR, N, DS)
    car = parked("car", 30.0, 0.1)
    problem = core.path_problem(scene([car], road=(-5.0, 5.0)), risk("car"), corridor(-4.1, 4.1), STRAIGHT)
    assert clearance(solver.solve(problem).d, car).min() < 0.0


def test_risk_obstacle_with_one_fitting_side_takes_it():
    solver = SqpPathSolver(ROOMY, CAR, N, DS)
    car = parked("car", 30.0, -0.2)  # right of it: d ≤ −2.1 is outside the corridor; left fits
    result = plan_path(solver, scene([car]), risk("car"), corridor(-0.8, 4.25), STRAIGHT)
    assert result.status is PathStatus.OPTIMAL, result.message
    assert clearance(result.path.d, car).min() >= -1e-4
    assert np.all(result.path.d[np.abs(S - 30.0) <= HALF_L] > car.d)


def test_risk_obstacle_that_fits_no_side_blocks():
    solver = SqpPathSolver(ROOMY, CAR, N, DS)
    car = parked("car", 30.0, 1.5)  # left needs d ≥ 3.4, right d ≤ −0.4: neither inside [−0.3, 3.0]
    result = plan_path(solver, scene([car]), risk("car"), corridor(-0.3, 3.0), STRAIGHT)
    assert result.status is PathStatus.BLOCKED
    assert result.stop_s is not None and result.stop_s <= car.s - HALF_L - 0.5 * CAR.length + DS


# -- solver guarantees ---------------------------------------------------------------------------
def _unreachable(budget: Budget | None = None) -> PathProblem:
    """Unreachable from d_0 = 0 in 1 m: many iterations (a risk row on the way too)."""
    risk = np.full((1, N), np.nan)
    risk[0, 2:30] = 2.0
    return PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(3.0, 4.25), np.zeros(N - 1), risk_d=risk, budget=budget)


def test_sqp_stops_when_its_work_budget_is_spent(monkeypatch):
    def no_clock() -> float:
        raise AssertionError("a clock read without a clock passed in")

    monkeypatch.setattr(time, "thread_time", no_clock)  # in process and under the sim clock: no clock read
    sqp = SqpPathSolver(OptimizerConfig(work_budget=20), CAR, N, DS)
    budget = Budget.for_call(sqp.config)
    sol = sqp.solve(_unreachable(budget))
    assert sol.status is PathStatus.FALLBACK and "work budget (20 units) spent" in sol.message
    # checked before every QP pass and trial point, each run's first iteration whole (a QP and its line search)
    assert 20 <= budget.spent <= 20 + MAX_PASSES + MAX_TRIAL_POINTS
    assert sol.stop_s == 1.0  # the last iterate, driven through the model, is not driven past where it leaves
    again = sqp.solve(_unreachable())  # a count, not a clock: the same answer every time
    assert again.iterations == sol.iterations and np.array_equal(again.d, sol.d)


def test_a_call_takes_the_budget_its_problem_gives():
    sqp = SqpPathSolver(OptimizerConfig(work_budget=10**6), CAR, N, DS)
    sol = sqp.solve(_unreachable(Budget(work=15)))
    assert sol.status is PathStatus.FALLBACK and "work budget (15 units) spent" in sol.message


def test_a_clock_passed_in_adds_its_deadline():
    ticks = iter(np.arange(0.0, 1e4, 0.01))  # each reading of the clock: another 10 ms of CPU
    sqp = SqpPathSolver(OptimizerConfig(work_budget=10**6, time_budget=0.025), CAR, N, DS)
    budget = Budget.for_call(sqp.config, clock=lambda: float(next(ticks)))
    sol = sqp.solve(_unreachable(budget))
    assert sol.status is PathStatus.FALLBACK and "deadline 25 ms" in sol.message
    assert sol.iterations <= 2  # the clock is read between iterations, a QP's passes and trial points


def test_sqp_unreachable_corridor_is_a_fallback_with_the_default_limits():
    sqp = SqpPathSolver(OptimizerConfig(), CAR, N, DS)
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(3.0, 4.25), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and "leaves the corridor" in sol.message and sol.stop_s == 1.0
    assert sol.iterations <= sqp.config.sqp_max_iter


def test_sqp_gives_up_after_its_iteration_limit():
    # the work budget out of the way: the per-start iteration cap ends it
    sqp = SqpPathSolver(OptimizerConfig(work_budget=10**6, sqp_max_iter=2), CAR, N, DS)
    sol = sqp.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), corridor(3.0, 4.25), np.zeros(N - 1)))
    assert sol.status is PathStatus.FALLBACK and "no convergence after 2 iterations" in sol.message


_SMALL: dict[str, tuple[IpoptPathSolver, SqpPathSolver]] = {}
RISK_EXAMPLES = 300 if os.environ.get("FCP_SLOW") == "1" else 25


def _small() -> tuple[IpoptPathSolver, SqpPathSolver]:
    if not _SMALL:
        _SMALL["pair"] = (IpoptPathSolver(OptimizerConfig(), CAR, 40, DS), SqpPathSolver(ROOMY, CAR, 40, DS))
    return _SMALL["pair"]


@settings(max_examples=RISK_EXAMPLES, deadline=None)
@given(
    rows=st.lists(st.tuples(st.integers(3, 30), st.integers(4, 20), st.floats(-1.5, 1.5), st.floats(-0.05, 0.05)),
                  min_size=1, max_size=2),
    d0=st.floats(-1.0, 1.0),
    phi0=st.floats(-0.2, 0.2),
    lb=st.floats(-3.0, -1.5),
    ub=st.floats(1.5, 3.0),
)
def test_sqp_risk_minimum_no_worse_than_ipopt(rows, d0, phi0, lb, ub):
    n = 40
    s = np.arange(n) * DS
    risk_d = np.full((len(rows), n), np.nan)
    for i, (start, length, d_hat, drift) in enumerate(rows):
        k = np.arange(start, min(start + length, n))
        risk_d[i, k] = d_hat + drift * (k - start)  # a predicted car drifting sideways
    problem = PathProblem(EgoFrenet(0.0, d0, phi0, 5.0), corridor(lb, ub, s), np.zeros(n - 1), risk_d=risk_d)
    ipopt, sqp = _small()
    ref, fast = ipopt.solve(problem), sqp.solve(problem)
    if ref.status is PathStatus.FALLBACK:
        return
    assert fast.status is not PathStatus.FALLBACK, fast.message
    valued = np.isfinite(risk_d)
    same_side = np.array_equal(np.sign(fast.d - risk_d)[valued], np.sign(ref.d - risk_d)[valued])
    assert fast.cost <= ref.cost * (1 + 1e-6) + 1e-9 or same_side, (fast.cost, ref.cost, fast.message)
