"""What a solve's answer is (services/optimizer/outcome.py): the status a converged solve has earned, the safe path
when a solve fails, and the contract that no solver failure leaves `solve`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from common.model import Array, Corridor, EgoFrenet, Path, PathStatus
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.outcome import (
    corridor_excess,
    earliest,
    fallback_solution,
    first_left_s,
    guarded_solve,
    honest_status,
)
from services.optimizer.problem import SLACK_TOL, FrenetSolution, NlpData, PathProblem

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
N = 10
S = np.arange(N, dtype=float)
ALPHA_MAX = 0.1  # ᾱ [m]


def corridor(lb: float = -1.0, ub: float = 1.0, blocked_from: int | None = None) -> Corridor:
    d_lb, d_ub = np.full(N, lb), np.full(N, ub)
    blocked = np.zeros(N, dtype=bool)
    if blocked_from is not None:
        blocked[blocked_from:] = True
        d_lb[blocked_from:], d_ub[blocked_from:] = 1.0, -1.0
    return Corridor(s=S.copy(), d_lb=d_lb, d_ub=d_ub, blocked=blocked)


def problem(c: Corridor, previous: Path | None = None, ego_d: float = 0.0) -> PathProblem:
    return PathProblem(EgoFrenet(0.0, ego_d, 0.0, 5.0), c, np.zeros(N - 1), previous=previous)


def converged(d: Array) -> FrenetSolution:
    return FrenetSolution(status=PathStatus.OPTIMAL, s=S.copy(), d=np.asarray(d, dtype=float), phi=np.zeros(N),
                          u=np.zeros(N - 1), alpha=np.zeros(N), cost=1.5, iterations=3, solve_ms=0.0, max_slack=0.0,
                          solver="test", message="converged")


def path_at(d: Array) -> Path:
    d = np.asarray(d, dtype=float)
    return Path(s=S.copy(), d=d, phi=np.zeros(N), u=np.zeros(N - 1), x=S.copy(), y=d, yaw=np.zeros(N),
                kappa=np.zeros(N))


# -- how far a path leaves the corridor ------------------------------------------------------------------------
def test_the_excess_counts_the_open_knots_after_the_ego_only():
    d = np.array([5.0, 0.0, 1.5, -1.25, 0.5, 0.0, 3.0, 3.0, 3.0, 3.0])
    excess = corridor_excess(corridor(blocked_from=6), d)
    np.testing.assert_allclose(excess, [0.0, -1.0, 0.5, 0.25, -0.5, -1.0, 0.0, 0.0, 0.0, 0.0])
    assert first_left_s(corridor(blocked_from=6), d, 0.3) == 2.0
    assert first_left_s(corridor(blocked_from=6), d, 0.5) is None  # 0.5 m is within a 0.5 m tolerance


def test_earliest_of_the_stops():
    assert earliest(None, 4.0, 2.5) == 2.5
    assert earliest(None, None) is None
    assert earliest() is None


# -- the status a converged solve has earned -------------------------------------------------------------------
@pytest.mark.parametrize(("out", "status"), [(0.0, PathStatus.OPTIMAL), (0.5 * SLACK_TOL, PathStatus.OPTIMAL),
                                             (0.05, PathStatus.SLACKED), (ALPHA_MAX, PathStatus.SLACKED)])
def test_a_path_within_alpha_max_of_the_corridor_is_optimal_or_slacked(out, status):
    d = np.zeros(N)
    d[4] = 1.0 + out
    sol = honest_status(problem(corridor()), converged(d), ALPHA_MAX)
    assert sol.status is status and sol.stop_s is None and sol.message == "converged"
    assert sol.max_slack == pytest.approx(out, abs=1e-15)


def test_a_path_further_out_is_a_fallback_stopped_where_it_leaves():
    d = np.zeros(N)
    d[4], d[7] = 1.3, 1.5
    sol = honest_status(problem(corridor()), converged(d), ALPHA_MAX)
    assert sol.status is PathStatus.FALLBACK and sol.stop_s == 4.0
    assert sol.max_slack == pytest.approx(0.5) and "infeasible" in sol.message
    np.testing.assert_array_equal(sol.d, d)  # the path is kept: it is driven up to its stop


def test_a_blocked_corridor_is_blocked_at_its_first_blocked_knot_whatever_the_slack():
    d = np.zeros(N)
    d[8] = 3.0  # past the stop: constrains nothing
    sol = honest_status(problem(corridor(blocked_from=6)), converged(d), ALPHA_MAX)
    assert sol.status is PathStatus.BLOCKED and sol.stop_s == 6.0 and sol.max_slack == 0.0
    assert sol.message.startswith("converged; blocked at s = 6.00 m")
    d[2] = 1.3  # and out of it before the stop: a fallback stopped at knot 2
    sol = honest_status(problem(corridor(blocked_from=6)), converged(d), ALPHA_MAX)
    assert sol.status is PathStatus.FALLBACK and sol.stop_s == 2.0


def test_a_fallback_keeps_its_own_stop():
    failed = replace(converged(np.zeros(N)), status=PathStatus.FALLBACK, stop_s=3.0)
    assert honest_status(problem(corridor(blocked_from=6)), failed, ALPHA_MAX) is failed


# -- the safe path of a failed solve ---------------------------------------------------------------------------
def test_the_option_that_stays_in_the_corridor_longest_is_driven():
    leaves_at_3 = np.where(S >= 3, 2.0, 0.0)
    leaves_at_6 = np.where(S >= 6, 2.0, 0.0)
    later = fallback_solution(problem(corridor(), previous=path_at(leaves_at_6)), "test", "sqp: failed",
                              alpha_max=ALPHA_MAX, candidate=(leaves_at_3, np.zeros(N), np.zeros(N - 1)))
    assert later.message == "sqp: failed; fallback: previous path, leaves the corridor at s = 6.00 m"
    np.testing.assert_array_equal(later.d, leaves_at_6)
    assert later.status is PathStatus.FALLBACK and later.stop_s == 6.0 and np.isnan(later.cost)
    first = fallback_solution(problem(corridor(), previous=path_at(leaves_at_3)), "test", "sqp: failed",
                              alpha_max=ALPHA_MAX, candidate=(leaves_at_6, np.zeros(N), np.zeros(N - 1)))
    assert "fallback: last iterate" in first.message and first.stop_s == 6.0


def test_of_equal_options_the_newer_plan_is_driven():
    inside = np.full(N, 0.5)
    sol = fallback_solution(problem(corridor(), previous=path_at(np.zeros(N))), "test", "x",
                            candidate=(inside, np.zeros(N), np.zeros(N - 1)))
    assert sol.message == "x; fallback: last iterate" and sol.stop_s is None
    np.testing.assert_array_equal(sol.d, inside)


def test_without_options_the_lane_is_held_at_the_ego_s_d_up_to_the_stop():
    sol = fallback_solution(problem(corridor(lb=0.5, ub=2.0, blocked_from=6), ego_d=0.8), "test", "x")
    np.testing.assert_array_equal(sol.d, np.full(N, 0.8))
    assert not sol.phi.any() and not sol.u.any() and sol.stop_s == 6.0
    assert sol.message == "x; fallback: lane held at the ego's d"
    non_finite = (np.full(N, np.nan), np.zeros(N), np.zeros(N - 1))  # a candidate with NaN is no option
    assert fallback_solution(problem(corridor()), "test", "x", candidate=non_finite).message.endswith("ego's d")


def test_a_malformed_corridor_still_gets_a_well_formed_path():
    bad = Corridor(s=np.array([0.0]), d_lb=np.array([0.0]), d_ub=np.array([1.0]), blocked=np.array([False]))
    sol = fallback_solution(PathProblem(EgoFrenet(4.0, float("nan"), 0.0, 5.0), bad, np.zeros(0)), "test", "x")
    np.testing.assert_array_equal(sol.s, [4.0, 5.0])
    np.testing.assert_array_equal(sol.d, [0.0, 0.0])
    assert sol.stop_s is None and len(sol.u) == 1


# -- the PathSolver contract -----------------------------------------------------------------------------------
class Stub:
    """The PathSolver attributes `guarded_solve` reads."""

    name, ego, n, ds, config = "stub", CAR, N, 1.0, OptimizerConfig(alpha_max=ALPHA_MAX)


def guarded(c: Corridor, solve: Callable[[PathProblem, NlpData], FrenetSolution]) -> FrenetSolution:
    return guarded_solve(Stub(), problem(c), solve)


def test_a_solver_s_answer_gets_its_honest_status():
    seen: list[NlpData] = []

    def solve(p: PathProblem, data: NlpData) -> FrenetSolution:
        seen.append(data)
        return converged(np.zeros(N))

    sol = guarded(corridor(blocked_from=6), solve)
    assert sol.status is PathStatus.BLOCKED and sol.stop_s == 6.0
    assert seen[0].open_knots == 6  # the NLP's numbers of this problem


def test_no_solver_failure_leaves_solve():
    def raising(p: PathProblem, data: NlpData) -> FrenetSolution:
        raise FloatingPointError("exploded")

    def non_finite(p: PathProblem, data: NlpData) -> FrenetSolution:
        return converged(np.full(N, np.nan))

    sol = guarded(corridor(), raising)
    assert sol.status is PathStatus.FALLBACK and sol.message.startswith("solver error: FloatingPointError: exploded")
    sol = guarded(corridor(), non_finite)
    assert sol.status is PathStatus.FALLBACK and sol.message.startswith("solver returned a non-finite path")
    assert np.isfinite(sol.d).all()


def test_a_problem_the_nlp_cannot_take_is_rejected_before_the_solver():
    def never(p: PathProblem, data: NlpData) -> FrenetSolution:
        raise AssertionError("the solver was called")

    short = Corridor(s=S[:5].copy(), d_lb=np.full(5, -1.0), d_ub=np.full(5, 1.0), blocked=np.zeros(5, dtype=bool))
    sol = guarded_solve(Stub(), PathProblem(EgoFrenet(0.0, 0.0, 0.0, 5.0), short, np.zeros(4)), never)
    assert sol.status is PathStatus.FALLBACK and sol.message.startswith("rejected: corridor has 5 knots")
