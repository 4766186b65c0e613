"""Every path the Path Optimizer returns is drivable, on random corridors open, narrow, closed and out of
reach, with risk rows and on curved roads: its curvature within the car's, its footprint in the corridor up to
where the status lets it be driven (issue 34, point 3) — and the SQP's converged cost is never more than 0.1 %
above IPOPT's from the same start on the same problem, wherever IPOPT finds a drivable optimum (point 4). Examples are derandomized in CI; FCP_SLOW=1
draws 400 new ones a run."""

from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from common.frenet import ReferencePath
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
from services.optimizer import core
from services.optimizer.config import OptimizerConfig
from services.optimizer.core import SLACK_TOL, IpoptPathSolver, SqpPathSolver, make_solver, plan_path

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
N, DS = 40, 1.0
S = np.arange(N) * DS
NO_PARTITION = Partition(lower=(), upper=(), risk=(), blocked=(), policy="test")
EXAMPLES = 400 if os.environ.get("FCP_SLOW") == "1" else 60
CONFIG = OptimizerConfig()
ROOMY = CONFIG.model_copy(update={"work_budget": 10**6})  # the optimum, not the budget, is what is compared here
_SOLVERS: dict[str, object] = {}


def solvers() -> tuple[core.PathSolver, IpoptPathSolver, SqpPathSolver]:
    """The default solver (SQP, IPOPT backup, the default work budget), IPOPT, and the SQP with work to spare."""
    if not _SOLVERS:
        _SOLVERS["default"] = make_solver(CONFIG, CAR, N, DS)
        _SOLVERS["ipopt"] = IpoptPathSolver(ROOMY, CAR, N, DS)
        _SOLVERS["sqp"] = SqpPathSolver(ROOMY, CAR, N, DS)
    return _SOLVERS["default"], _SOLVERS["ipopt"], _SOLVERS["sqp"]  # type: ignore[return-value]


def arc(curvature: float) -> ReferencePath:
    """A reference of constant curvature [1/m] (0: straight), 120 m long from (−20, 0) heading +x."""
    t = np.linspace(-20.0, 100.0, 481)
    if curvature == 0.0:
        return ReferencePath(np.column_stack([t, np.zeros_like(t)]))
    r = 1.0 / curvature
    return ReferencePath(np.column_stack([r * np.sin(t / r), r * (1.0 - np.cos(t / r))]))


def predicted(oid: str, d_hat: np.ndarray) -> FrenetObstacle:
    """A moving obstacle whose prediction gives the risk row d̂ (NaN where it has none)."""
    k = int(np.flatnonzero(np.isfinite(d_hat))[0])
    s, d = float(S[k]), float(d_hat[k])
    outline = np.array([[s - 2.3, d - 0.9], [s + 2.3, d - 0.9], [s + 2.3, d + 0.9], [s - 2.3, d + 0.9]])
    return FrenetObstacle(id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=s, d=d, heading=math.pi, speed=3.0,
                          vs=-3.0, vd=0.0, outline=outline, points=outline, footprint=outline, dynamic=True,
                          predicted_d=d_hat)


@st.composite
def hard_cases(draw: st.DrawFn) -> tuple[EgoFrenet, Corridor, ReferencePath, tuple[FrenetObstacle, ...]]:
    """A lane with obstacle bumps on either bound (some closing it, some out of the ego's reach), sometimes
    blocked from a knot on, on a straight or curved road, with up to two predicted cars across it."""
    lb = np.full(N, draw(st.floats(-3.0, 0.0)))
    ub = np.full(N, draw(st.floats(0.5, 4.0)))
    for _ in range(draw(st.integers(0, 3))):
        start, length = draw(st.integers(1, N - 2)), draw(st.integers(1, 20))
        (lb if draw(st.booleans()) else ub)[start : start + length] = draw(st.floats(-1.5, 3.0))
    blocked = lb > ub
    closed_from = draw(st.none() | st.integers(3, N - 1))
    if closed_from is not None:
        blocked = blocked | (S >= closed_from)
    ref = arc(draw(st.sampled_from([0.0, 0.03, -0.06, 0.12])))
    cars = []
    for i in range(draw(st.integers(0, 2))):
        start, length = draw(st.integers(2, N - 5)), draw(st.integers(4, 25))
        k = np.arange(start, min(start + length, N))
        d_hat = np.full(N, np.nan)
        d_hat[k] = draw(st.floats(-1.5, 1.5)) + draw(st.floats(-0.05, 0.05)) * (k - start)
        cars.append(predicted(f"car{i}", d_hat))
    ego = EgoFrenet(0.0, draw(st.floats(-1.0, 1.0)), draw(st.floats(-0.2, 0.2)), 5.0)
    return ego, Corridor(s=S.copy(), d_lb=lb, d_ub=ub, blocked=blocked), ref, tuple(cars)


def scene(ego: EgoFrenet, cars: tuple[FrenetObstacle, ...]) -> FrenetScene:
    return FrenetScene(ego=ego, static=(), dynamic=cars, grid=Grid(0.0, DS, N), road=RoadLimits(-6.0, 6.0))


@settings(max_examples=EXAMPLES, deadline=None)
@given(case=hard_cases())
def test_every_path_is_drivable_up_to_where_its_status_lets_it_be_driven(case):
    ego, cor, ref, cars = case
    default, _, _ = solvers()
    result = plan_path(default, scene(ego, cars), NO_PARTITION, cor, ref)
    path = result.path
    assert all(np.all(np.isfinite(a)) for a in (path.d, path.phi, path.x, path.y, path.kappa))
    limit = math.inf if result.stop_s is None else result.stop_s
    driven = path.s < limit  # the knots the car may reach
    # the curvature: the car's at every knot it may reach, at every knot at all unless the path is a FALLBACK
    bends = np.abs(path.kappa) > CAR.max_curvature * (1 + core.KAPPA_TOL)
    assert not np.any(bends & driven), (result.status, result.message)
    assert result.status is PathStatus.FALLBACK or not bends.any(), result.message
    # the footprint in the corridor up to there (and the first blocked knot): within the slack the status admits
    open_ = driven & (path.s < (cor.first_blocked_s if cor.blocked.any() else math.inf))
    open_[0] = False  # the ego's own knot
    allowed = {PathStatus.OPTIMAL: SLACK_TOL}.get(result.status, CONFIG.alpha_max) + 1e-6
    excess = np.maximum(cor.d_lb - path.d, path.d - cor.d_ub)
    assert np.all(excess[open_] <= allowed), (result.status, float(excess[open_].max()), result.message)
    # honest: BLOCKED exactly where the corridor closes (or a FALLBACK stopped no later), OPTIMAL only on an open one
    if cor.blocked.any():
        assert result.status in (PathStatus.BLOCKED, PathStatus.FALLBACK), result.message
        assert result.stop_s is not None and result.stop_s <= cor.first_blocked_s
        if result.status is PathStatus.BLOCKED:
            assert result.stop_s == cor.first_blocked_s
    elif result.status is PathStatus.OPTIMAL:
        assert result.max_slack <= SLACK_TOL


@settings(max_examples=EXAMPLES, deadline=None)
@given(case=hard_cases())
def test_the_sqp_ends_no_worse_than_ipopt_from_the_same_start(case):
    ego, cor, ref, cars = case
    _, ipopt, sqp = solvers()
    problem = core.path_problem(scene(ego, cars), NO_PARTITION, cor, ref)
    reference, fast = ipopt.solve(problem), sqp.solve(problem)
    if reference.status is PathStatus.FALLBACK:
        # no drivable optimum to compare with: IPOPT did not converge, or the corridor is out of reach (the elastic
        # NLP's optimum leaves it by more than ᾱ); what counts there is the other test's: a path stopped before it
        return
    assert math.isfinite(fast.cost), f"sqp failed where ipopt converged: {fast.message}"
    assert fast.cost <= reference.cost * (1 + 1e-3) + 1e-9, (fast.cost, reference.cost, fast.message)
