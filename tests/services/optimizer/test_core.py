"""Path Optimizer core: the NLP of Sec. III-D, its solver wrapper and the stage function."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path as FilePath

import casadi
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from common.frenet import ReferencePath
from common.model import (
    Corridor,
    EgoFrenet,
    EgoState,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObjectKind,
    ObstacleKind,
    Partition,
    PathStatus,
    PerceivedObject,
    RoadLimits,
)
from common.scenario import Vehicle, load_scenario
from services.optimizer.config import OptimizerConfig
from services.optimizer.core import (
    SLACK_TOL,
    IpoptPathSolver,
    PathProblem,
    make_solver,
    plan_path,
    risk_rows,
    to_map,
)
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.core import process

SCENARIOS = FilePath(__file__).resolve().parents[3] / "scenarios"
CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
N, DS = 100, 1.0
S = np.arange(N) * DS
STRAIGHT = ReferencePath([[0.0, 0.0], [300.0, 0.0]])
NO_PARTITION = Partition(lower=(), upper=(), risk=(), blocked=(), policy="test")


@pytest.fixture(scope="module")
def solver() -> IpoptPathSolver:
    return IpoptPathSolver(OptimizerConfig(), CAR, N, DS)


def corridor(lb, ub, s=S) -> Corridor:
    lb, ub = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
    return Corridor(s=np.asarray(s, dtype=float), d_lb=lb, d_ub=ub, blocked=lb > ub)


def parked_car_corridor(s=S) -> Corridor:
    """Road bounds for the ego's centre [−0.8, 4.25]; a car parked at d = −1.2 lifts d_lb to 1.2 on s ∈ [20, 35]."""
    lb = np.where((s >= 20.0) & (s <= 35.0), 1.2, -0.8)
    return corridor(lb, np.full(len(s), 4.25), s)


def scene(ego: EgoFrenet, static=(), dynamic=(), n=N) -> FrenetScene:
    return FrenetScene(
        ego=ego, static=tuple(static), dynamic=tuple(dynamic), grid=Grid(ego.s, DS, n), road=RoadLimits(-1.75, 5.25)
    )


def box_obstacle(oid: str, s: float, d: float, dynamic: bool = False, predicted_d=None) -> FrenetObstacle:
    outline = np.array([[s - 2.5, d - 1.0], [s + 2.5, d - 1.0], [s + 2.5, d + 1.0], [s - 2.5, d + 1.0]])
    return FrenetObstacle(
        id=oid,
        kind=ObstacleKind.VEHICLE,
        members=(oid,),
        s=s,
        d=d,
        heading=0.0,
        speed=0.0,
        vs=0.0,
        vd=0.0,
        outline=outline,
        points=outline,
        footprint=outline,
        dynamic=dynamic,
        predicted_d=None if predicted_d is None else np.asarray(predicted_d, dtype=float),
    )


def rollout(d0: float, phi0: float, u: np.ndarray, ds: float, lr: float) -> tuple[np.ndarray, np.ndarray]:
    """The space-domain bicycle model of the paper, integrated from (d0, φ0)."""
    d, phi = [d0], [phi0]
    for uk in u:
        heading = phi[-1] + uk
        d.append(d[-1] + np.tan(heading) * ds)
        phi.append(phi[-1] + ds / lr * np.sin(uk) / np.cos(heading))
    return np.array(d), np.array(phi)


# -- (a) the β under-approximation of Sec. III-D ---------------------------------------------
def _beta_gap(a: float, delta: np.ndarray) -> np.ndarray:
    """|β| − a·|δ| with β = atan(a·tan δ); the paper shows it is ≥ 0 for a ∈ (0, 1]."""
    return np.abs(np.arctan(a * np.tan(delta))) - a * np.abs(delta)


DENSE_DELTA = np.linspace(-np.pi / 2, np.pi / 2, 20001)[1:-1]


@pytest.mark.parametrize("scenario", ["paper_comparative.json", "curved_road.json", "mushr_track.json"])
def test_beta_under_approximation_for_example_vehicles(scenario):
    shape = load_scenario(SCENARIOS / scenario).ego.vehicle
    assert np.all(_beta_gap(shape.slip_ratio, DENSE_DELTA) >= -1e-12)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(min_value=1e-6, max_value=1.0), delta=st.floats(min_value=-1.5707963, max_value=1.5707963))
def test_beta_under_approximation_property(a, delta):
    assert _beta_gap(a, np.array([delta]))[0] >= -1e-12
    assert np.all(_beta_gap(a, DENSE_DELTA[::20]) >= -1e-12)


def test_beta_bound_fails_for_a_above_one():
    # The check itself can fail: a > 1 is not a slip ratio and the bound does not hold.
    assert np.any(_beta_gap(1.5, DENSE_DELTA) < -1e-3)


# -- (b) parked car on a straight road ----------------------------------------------------------
def test_parked_car_path_deviates_and_returns(solver):
    cor = parked_car_corridor()
    result = plan_path(solver, scene(EgoFrenet(0.0, 0.0, 0.0, 5.0)), NO_PARTITION, cor, STRAIGHT)
    path = result.path
    assert result.status is PathStatus.OPTIMAL, result.message
    assert result.max_slack <= SLACK_TOL
    assert result.solver == "ipopt" and result.iterations > 0 and result.solve_ms > 0
    assert np.all(path.d[1:] >= cor.d_lb[1:] - result.max_slack - 1e-7)
    assert np.all(path.d[1:] <= cor.d_ub[1:] + result.max_slack + 1e-7)
    assert np.all(np.abs(path.u) <= CAR.u_max + 1e-6)  # ū = 0 on a straight road
    beside = (S >= 20.0) & (S <= 35.0)
    assert np.all(path.d[beside] >= 1.2 - 1e-4)  # passes left of the car
    assert np.all(np.abs(path.d[S >= 60.0]) < 0.2)  # and comes back
    # Smoothly: it starts moving well before the car and the heading never jumps.
    assert path.d[10] > 0.3
    assert np.max(np.abs(np.diff(path.phi))) < 0.05
    assert np.max(np.abs(path.kappa)) < 0.1
    np.testing.assert_allclose(path.x, S, atol=1e-9)
    np.testing.assert_allclose(path.y, path.d, atol=1e-9)


# -- (c) the model holds along the solution ---------------------------------------------------
def test_resimulated_model_reproduces_solution(solver):
    problem = PathProblem(EgoFrenet(0.0, 0.3, 0.05, 5.0), parked_car_corridor(), np.zeros(N - 1))
    sol = solver.solve(problem)
    assert sol.status is PathStatus.OPTIMAL
    assert sol.d[0] == 0.3 and sol.phi[0] == 0.05
    d, phi = rollout(0.3, 0.05, sol.u, DS, CAR.lr)
    np.testing.assert_allclose(d, sol.d, atol=1e-6)
    np.testing.assert_allclose(phi, sol.phi, atol=1e-6)


# -- (d) curved road: curvature-induced input limits ----------------------------------------
def test_curved_road_respects_curvature_limits():
    sc = load_scenario(SCENARIOS / "curved_road.json")
    shape = sc.ego.vehicle
    ref = ReferencePath(sc.reference_path.waypoints)
    s = 10.0 + S
    lb = np.where((s >= 47.0) & (s <= 57.0), 1.5, sc.road.right_limit + 1.0)
    cor = corridor(lb, np.full(N, sc.road.left_limit - 1.0), s)
    solver = IpoptPathSolver(OptimizerConfig(), shape, N, DS)
    result = plan_path(solver, scene(EgoFrenet(10.0, 0.0, 0.0, 4.0)), NO_PARTITION, cor, ref)
    path = result.path
    u_bar = np.arctan(shape.lr / DS * ref.heading_changes(s))
    assert np.max(np.abs(u_bar)) > 0.02  # the curve is in the horizon
    assert result.status is PathStatus.OPTIMAL, result.message
    assert np.all(np.abs(path.u + u_bar) <= shape.u_max + 1e-6)
    assert np.all(path.d[1:] >= cor.d_lb[1:] - result.max_slack - 1e-7)
    assert np.all(path.d[1:] <= cor.d_ub[1:] + result.max_slack + 1e-7)
    assert np.max(np.abs(path.kappa)) <= np.tan(shape.max_steer) / (shape.lf + shape.lr)
    # The map-frame path follows the left turn: yaw ends near the reference's +π/2.
    assert abs(path.yaw[-1] - np.pi / 2) < 0.1


def test_curvature_limit_binds_with_weak_steering():
    # δ_max = 0.12 rad leaves u_max only just above the ū ≈ 0.07 the curve itself needs.
    sc = load_scenario(SCENARIOS / "curved_road.json")
    shape = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.12)
    ref = ReferencePath(sc.reference_path.waypoints)
    s = 10.0 + S
    cor = corridor(np.where((s >= 47.0) & (s <= 57.0), 1.5, -1.0), np.full(N, 4.25), s)
    sol = IpoptPathSolver(OptimizerConfig(), shape, N, DS).solve(
        PathProblem(EgoFrenet(10.0, 0.0, 0.0, 4.0), cor, ref.heading_changes(s))
    )
    u_bar = np.arctan(shape.lr / DS * ref.heading_changes(s))
    assert sol.status is PathStatus.OPTIMAL, sol.message
    assert np.max(np.abs(sol.u + u_bar)) <= shape.u_max + 1e-6
    assert np.max(np.abs(sol.u + u_bar)) >= shape.u_max - 1e-4  # the limit is active
    assert np.all(sol.d[1:] >= cor.d_lb[1:] - 1e-4)


def test_to_map_curvature_of_a_circle_offset():
    radius = 30.0
    t = np.linspace(0.0, np.pi / 2, 200)
    ref = ReferencePath(np.column_stack([radius * np.sin(t), radius * (1 - np.cos(t))]))
    s = np.arange(0.0, 40.0, 1.0)
    path = to_map(s, np.full(len(s), 2.0), np.zeros(len(s)), np.zeros(len(s) - 1), ref)
    # d = 2 m to the left of a left turn: a circle of radius R − 2.
    np.testing.assert_allclose(path.kappa[2:-2], 1.0 / (radius - 2.0), rtol=2e-3)
    np.testing.assert_allclose(np.hypot(path.x, path.y - radius), radius - 2.0, atol=1e-3)


# -- (e) infeasible corridors never raise ------------------------------------------------------
def test_blocked_span_is_the_short_problem_up_to_it(solver):
    lb, ub = np.full(N, -0.8), np.full(N, 4.25)
    span = (S >= 40.0) & (S < 50.0)
    lb[span], ub[span] = 2.5, -0.5  # lb > ub by 3 m
    ego = EgoFrenet(0.0, 0.3, 0.05, 5.0)
    sol = solver.solve(PathProblem(ego, corridor(lb, ub), np.zeros(N - 1)))
    # The status says where the road is closed; up to there the path keeps its corridor, no slack.
    assert sol.status is PathStatus.BLOCKED and sol.stop_s == 40.0
    assert sol.max_slack <= SLACK_TOL and "blocked" in sol.message
    # The knots from the stop on constrain nothing: the path and cost are the open problem's on the 40 knots
    # before it (the tail costs only its steering, which it does not need: straight on at its heading)
    short = IpoptPathSolver(OptimizerConfig(), CAR, 40, DS).solve(
        PathProblem(ego, corridor(lb[:40], ub[:40], S[:40]), np.zeros(39)))
    assert short.status is PathStatus.OPTIMAL
    np.testing.assert_allclose(sol.d[:40], short.d, atol=1e-5)
    assert sol.cost == pytest.approx(short.cost, rel=1e-6, abs=1e-8)
    np.testing.assert_allclose(sol.u[40:], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(sol.d[40:], 2), 0.0, atol=1e-6)


@pytest.mark.parametrize("lb_value", [0.5, 1.0, 3.0])
def test_ego_outside_corridor(solver, lb_value):
    cor = corridor(np.full(N, lb_value), np.full(N, 4.25))
    result = plan_path(solver, scene(EgoFrenet(0.0, 0.0, 0.0, 5.0)), NO_PARTITION, cor, STRAIGHT)
    assert np.all(np.isfinite(result.path.d)) and np.all(np.isfinite(result.path.kappa))
    assert np.max(np.abs(result.path.kappa)) <= CAR.max_curvature * (1 + 1e-6)  # drivable, whatever its status
    if lb_value == 0.5:  # within ᾱ of one knot's reach: slack
        assert result.status is PathStatus.SLACKED and result.max_slack > SLACK_TOL
    else:  # beyond it: the elastic path heads for the corridor as hard as the car can; not driven past knot 1
        assert result.status is PathStatus.FALLBACK and "leaves the corridor" in result.message
        assert result.stop_s == 1.0
        assert np.all(np.diff(result.path.d[:4]) > 0.3) and np.all(result.path.d[6:] >= lb_value - 1e-3)


_SMALL: list[IpoptPathSolver] = []


def _small_solver() -> IpoptPathSolver:
    if not _SMALL:
        _SMALL.append(IpoptPathSolver(OptimizerConfig(), CAR, 40, DS))
    return _SMALL[0]


@settings(max_examples=40, deadline=None)
@given(
    lb=st.floats(-2.0, 0.0),
    ub=st.floats(0.5, 4.0),
    bump_start=st.integers(0, 39),
    bump_len=st.integers(1, 15),
    bump_d=st.floats(-2.0, 3.0),
    bump_is_lower=st.booleans(),
    d0=st.floats(-2.0, 2.0),
    phi0=st.floats(-0.5, 0.5),
)
def test_never_raises_and_status_matches_feasibility(lb, ub, bump_start, bump_len, bump_d, bump_is_lower, d0, phi0):
    # An obstacle bump on one bound of a lane: a mix of open, slacked, blocked and infeasible cases.
    n = 40
    s = np.arange(n) * DS
    lbs, ubs = np.full(n, lb), np.full(n, ub)
    (lbs if bump_is_lower else ubs)[bump_start : bump_start + bump_len] = bump_d
    cor = corridor(lbs, ubs, s)
    sol = _small_solver().solve(PathProblem(EgoFrenet(0.0, d0, phi0, 5.0), cor, np.zeros(n - 1)))
    assert np.all(np.isfinite(sol.d)) and len(sol.d) == n and len(sol.u) == n - 1
    if sol.status is PathStatus.FALLBACK:
        assert sol.message and sol.stop_s is not None  # never driven past where it leaves the corridor
        return
    tol = SLACK_TOL if sol.status is PathStatus.OPTIMAL else sol.max_slack + 1e-6
    before = s < (cor.first_blocked_s if cor.blocked.any() else np.inf)  # past a stop nothing is constrained
    assert np.all(sol.d[1:][before[1:]] >= cor.d_lb[1:][before[1:]] - tol)
    assert np.all(sol.d[1:][before[1:]] <= cor.d_ub[1:][before[1:]] + tol)
    if cor.blocked.any():
        assert sol.status is PathStatus.BLOCKED and sol.stop_s == cor.first_blocked_s
    else:
        assert (sol.status is PathStatus.SLACKED) == (sol.max_slack > SLACK_TOL)
    assert np.all(np.abs(sol.u) <= CAR.u_max + 1e-6)
    d, phi = rollout(d0, phi0, sol.u, DS, CAR.lr)
    np.testing.assert_allclose(d, sol.d, atol=1e-6)
    np.testing.assert_allclose(phi, sol.phi, atol=1e-6)


# -- (f) risk terms -------------------------------------------------------------------------------
def test_dynamic_risk_pushes_path_away(solver):
    cor = corridor(np.full(N, -0.8), np.full(N, 4.25))
    ego = EgoFrenet(0.0, 0.0, 0.0, 5.0)
    predicted = np.full(N, np.nan)
    predicted[20:60] = 0.5
    oncoming = box_obstacle("oncoming", 40.0, 0.5, dynamic=True, predicted_d=predicted)
    free = plan_path(solver, scene(ego), NO_PARTITION, cor, STRAIGHT)
    risky = plan_path(solver, scene(ego, dynamic=[oncoming]), NO_PARTITION, cor, STRAIGHT)
    assert free.status is risky.status is PathStatus.OPTIMAL
    assert np.max(np.abs(free.path.d)) < 0.1  # only the weak corridor-centre pull
    assert np.all(risky.path.d[20:60] < free.path.d[20:60] - 0.1)  # away from d̂ = 0.5, to the right
    assert np.all(risky.path.d >= cor.d_lb - 1e-4)


def test_static_risk_obstacle_becomes_a_row():
    ob = box_obstacle("car", 30.0, 0.2)
    other = box_obstacle("lower", 60.0, -1.5)
    partition = Partition(lower=("lower",), upper=(), risk=("car",), blocked=(), policy="risk")
    rows = risk_rows(scene(EgoFrenet(0.0, 0.0, 0.0, 5.0), static=[ob, other]), partition, S)
    assert rows.shape == (1, N)
    covered = (S >= 27.5) & (S <= 32.5)
    np.testing.assert_allclose(rows[0, covered], 0.2)
    assert np.all(np.isnan(rows[0, ~covered]))


# -- (g) one NLP, reused ------------------------------------------------------------------------------
def test_solver_is_built_once_and_deterministic(monkeypatch):
    built = []
    real = casadi.nlpsol

    def counting(*args, **kwargs):
        built.append(args[0])
        return real(*args, **kwargs)

    monkeypatch.setattr(casadi, "nlpsol", counting)
    solver = make_solver(OptimizerConfig(solver="ipopt"), CAR, N, DS)
    problem = PathProblem(EgoFrenet(0.0, 0.1, 0.0, 5.0), parked_car_corridor(), np.zeros(N - 1))
    first, second = solver.solve(problem), solver.solve(problem)
    other = solver.solve(
        PathProblem(EgoFrenet(0.0, 0.1, 0.0, 5.0), corridor(np.full(N, -0.8), np.full(N, 4.25)), np.zeros(N - 1))
    )
    assert len(built) == 1
    assert first.status is PathStatus.OPTIMAL
    np.testing.assert_array_equal(first.d, second.d)
    np.testing.assert_array_equal(first.u, second.u)
    assert first.cost == second.cost and first.iterations == second.iterations
    assert np.max(np.abs(other.d - first.d)) > 0.5  # new bounds took effect without a rebuild


def test_warm_start_from_shifted_previous_reaches_same_optimum():
    solver = IpoptPathSolver(OptimizerConfig(lambda_consistency=0.0), CAR, N, DS)
    first = solver.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), parked_car_corridor(), np.zeros(N - 1)))
    previous = to_map(first.s, first.d, first.phi, first.u, STRAIGHT)
    s2 = S + 2.0
    ego2 = EgoFrenet(2.0, float(first.d[2]), float(first.phi[2]), 5.0)
    cold = solver.solve(PathProblem(ego2, parked_car_corridor(s2), np.zeros(N - 1)))
    warm = solver.solve(PathProblem(ego2, parked_car_corridor(s2), np.zeros(N - 1), previous=previous))
    assert cold.status is warm.status is PathStatus.OPTIMAL
    np.testing.assert_allclose(warm.d, cold.d, atol=1e-5)
    # Along the previous plan the new one agrees with it (Bellman: the tail of an optimum).
    np.testing.assert_allclose(warm.d[:60], first.d[2:62], atol=0.05)


def test_size_mismatch_is_rejected_not_raised(solver):
    n = 50
    s = np.arange(n) * DS
    cor = corridor(np.full(n, -1.0), np.full(n, 1.0), s)
    sol = solver.solve(PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), cor, np.zeros(n - 1)))
    assert sol.status is PathStatus.FALLBACK and "n=100" in sol.message
    assert len(sol.d) == n


# -- (h) failures → FALLBACK ------------------------------------------------------------------------
def test_nan_input_falls_back(solver):
    cor = parked_car_corridor()
    result = plan_path(solver, scene(EgoFrenet(0.0, float("nan"), 0.0, 5.0)), NO_PARTITION, cor, STRAIGHT)
    assert result.status is PathStatus.FALLBACK
    assert "non-finite" in result.message
    assert np.all(np.isfinite(result.path.d)) and np.all(np.isfinite(result.path.x))
    # the lane held (d = 0, parallel to the reference), driven only up to where it meets the parked car's bound
    np.testing.assert_allclose(result.path.d, 0.0)
    assert result.stop_s == 20.0


def test_solver_exception_falls_back_to_previous_path(solver, monkeypatch):
    good = plan_path(solver, scene(EgoFrenet(0.0, 0.0, 0.0, 5.0)), NO_PARTITION, parked_car_corridor(), STRAIGHT)

    def broken(**_):
        raise RuntimeError("factorisation exploded")

    monkeypatch.setattr(solver, "_nlp", broken)
    s2 = S + 1.5
    ego = EgoFrenet(1.5, 0.1, 0.0, 5.0)
    result = plan_path(solver, scene(ego), NO_PARTITION, parked_car_corridor(s2), STRAIGHT, previous=good.path)
    assert result.status is PathStatus.FALLBACK
    assert "factorisation exploded" in result.message and "previous path" in result.message
    np.testing.assert_allclose(result.path.s, s2)
    np.testing.assert_allclose(result.path.d[:-2], np.interp(s2, good.path.s, good.path.d)[:-2])


def test_plan_path_guards_a_raising_solver():
    class Raising:
        name, n, ds, ego = "raising", N, DS, CAR  # the PathSolver protocol's attributes

        def solve(self, problem):
            raise ValueError("boom")

    result = plan_path(Raising(), scene(EgoFrenet(0.0, 0.4, 0.0, 5.0)), NO_PARTITION, parked_car_corridor(), STRAIGHT)
    assert result.status is PathStatus.FALLBACK and "boom" in result.message
    assert result.solver == "raising"


# -- config ------------------------------------------------------------------------------------------
def test_config_is_frozen_and_strict():
    cfg = OptimizerConfig()
    with pytest.raises(ValidationError, match="frozen"):
        cfg.q_d = 2.0  # type: ignore[misc]
    with pytest.raises(ValidationError, match="extra"):
        OptimizerConfig(q_dd=1.0)  # type: ignore[call-arg]
    for name, info in OptimizerConfig.model_fields.items():
        assert info.description, name
        assert name == "solver" or "[" in info.description, name


def test_scaled_config_gives_a_similar_path():
    k = 0.1
    cfg = OptimizerConfig()
    small = cfg.scaled(k)
    assert small.alpha_max == pytest.approx(k * cfg.alpha_max)
    assert small.q_d == pytest.approx(cfg.q_d / k**2) and small.q_u == cfg.q_u
    assert small.lambda_dyn == pytest.approx(cfg.lambda_dyn * k**2)
    car = Vehicle(length=k * 4.5, width=k * 1.8, lf=k * 1.1, lr=k * 1.7, max_steer=0.6)
    big_cor = parked_car_corridor()
    small_cor = corridor(k * big_cor.d_lb, k * big_cor.d_ub, k * S)
    risk = np.full((1, N), np.nan)
    risk[0, 60:80] = 2.0
    big = IpoptPathSolver(cfg, CAR, N, DS).solve(
        PathProblem(EgoFrenet(0.0, 0.2, 0.0, 5.0), big_cor, np.zeros(N - 1), risk_d=risk)
    )
    tiny = IpoptPathSolver(small, car, N, k * DS).solve(
        PathProblem(EgoFrenet(0.0, k * 0.2, 0.0, 0.5), small_cor, np.zeros(N - 1), risk_d=k * risk)
    )
    assert big.status is tiny.status is PathStatus.OPTIMAL
    np.testing.assert_allclose(tiny.d, k * big.d, atol=k * 1e-4)
    np.testing.assert_allclose(tiny.u, big.u, atol=1e-4)


def _risk_rows_of(*objects: PerceivedObject, ego_speed: float = 20.0) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The PO's risk rows of real DP output: the ego at s = 0 on STRAIGHT, one row per dynamic obstacle id."""
    ego = EgoState(x=0.0, y=0.0, yaw=0.0, speed=ego_speed)
    sc = process(list(objects), ego, STRAIGHT, RoadLimits(-1.75, 5.25), PerceptionConfig())
    rows = {}
    for ob in sc.dynamic:  # one obstacle at a time: an obstacle of no weight has no row
        alone = risk_rows(replace(sc, dynamic=(ob,)), NO_PARTITION, sc.grid.s, Vehicle())
        rows[ob.id] = alone[0] if len(alone) else np.full(len(sc.grid.s), np.nan)
    return rows, sc.grid.s


def _car(oid: str, x: float, y: float, speed: float, yaw: float = 0.0) -> PerceivedObject:
    return PerceivedObject(id=oid, kind=ObjectKind.VEHICLE, x=x, y=y, yaw=yaw, speed=speed, length=4.5, width=1.8)


def test_a_car_going_the_ego_way_weighs_only_where_the_ego_meets_it():
    rows, s = _risk_rows_of(
        _car("lead_same_speed", 30.0, 0.0, 20.0),  # the ego never closes in: no weight anywhere
        _car("follower", -8.0, 0.0, 20.5),  # closes at 0.5 m/s: would meet the ego ~110 m on, past the grid
        _car("overtaker", -6.0, 0.0, 25.0),  # a follower meets the ego on the grid, but is not the ego's to avoid
        _car("lead_slower", 30.0, 3.5, 10.0),  # caught at s ≈ 60 m
        _car("oncoming", 80.0, 3.5, 10.0, yaw=np.pi),  # every knot its prediction sweeps (the paper's d̂_k)
    )
    assert np.all(np.isnan(rows["lead_same_speed"]))
    assert np.all(np.isnan(rows["follower"]))
    assert np.all(np.isnan(rows["overtaker"]))
    met = s[np.isfinite(rows["lead_slower"])]
    assert met.size > 0 and met.min() > 45.0 and met.max() < 75.0, met
    np.testing.assert_allclose(rows["lead_slower"][np.isfinite(rows["lead_slower"])], 3.5, atol=1e-6)
    assert np.isfinite(rows["oncoming"]).sum() > 60  # from the ego out to where it is now


def test_an_ego_at_rest_meets_no_car_going_its_way():
    rows, _ = _risk_rows_of(_car("lead_slower", 30.0, 0.0, 5.0), ego_speed=0.0)
    assert np.all(np.isnan(rows["lead_slower"]))
