"""The PO NLP's numbers (services/optimizer/problem.py): a problem checked and turned into per-knot values, the
guess a solve starts from, the model it satisfies, and the risk rows kept."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.model import Corridor, EgoFrenet, Path, PathStatus
from common.scenario import Vehicle
from services.optimizer.config import OptimizerConfig
from services.optimizer.problem import (
    FrenetSolution,
    PathProblem,
    ProblemError,
    curvature_limit,
    nearest_risk_rows,
    nlp_data,
    open_knots,
    resample_path,
    rollout,
    tracked,
    usable_path,
)

CAR = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
CONFIG = OptimizerConfig()
N, DS = 40, 1.0
S = np.arange(N) * DS


def corridor(lb: float = -1.0, ub: float = 2.0, s=S, blocked_from: int | None = None) -> Corridor:
    n = len(s)
    d_lb, d_ub, blocked = np.full(n, lb), np.full(n, ub), np.zeros(n, dtype=bool)
    if blocked_from is not None:
        blocked[blocked_from:] = True
        d_lb[blocked_from:], d_ub[blocked_from:] = 1.0, -1.0
    return Corridor(s=np.asarray(s, dtype=float), d_lb=d_lb, d_ub=d_ub, blocked=blocked)


EGO = EgoFrenet(0.0, 0.3, 0.05, 5.0)


def problem(c: Corridor | None = None, ego: EgoFrenet = EGO, **kw) -> PathProblem:
    return PathProblem(ego, corridor() if c is None else c, kw.pop("delta_psi_ref", np.zeros(N - 1)), **kw)


def assert_on_the_model(d: np.ndarray, phi: np.ndarray, u: np.ndarray, ds: float, lr: float) -> None:
    """d, φ at n knots [m, rad] are what the inputs u (n−1) [rad] drive the model to, knot by knot:
    d_{k+1} − d_k = tan(φ_k + u_k)·Δs, φ_{k+1} − φ_k = Δs/ℓr · sin u_k / cos(φ_k + u_k)."""
    heading = phi[:-1] + u
    np.testing.assert_allclose(np.diff(d), np.tan(heading) * ds, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(phi), ds / lr * np.sin(u) / np.cos(heading), rtol=0, atol=1e-12)


# -- a problem the NLP cannot take -------------------------------------------------------------------------------
@pytest.mark.parametrize(("bad", "message"), [
    (problem(corridor(s=np.arange(30.0))), "corridor has 30 knots, solver was built for n=40"),
    (problem(corridor(s=S * 1.1)), "corridor spacing is not the solver's Δs=1.0 m"),
    (problem(delta_psi_ref=np.zeros(N)), "delta_psi_ref has shape (40,), expected (39,)"),
    (problem(ego=EgoFrenet(0.0, math.inf, 0.0, 5.0)), "non-finite ego input"),
    (problem(corridor(lb=-math.nan)), "non-finite corridor input"),
    (problem(delta_psi_ref=np.full(N - 1, math.nan)), "non-finite Δψ̄ input"),
    (problem(risk_d=np.zeros((2, N - 1))), "risk_d has shape (2, 39), expected (m, 40)"),
])
def test_a_problem_of_another_size_or_with_non_finite_numbers_is_rejected(bad, message):
    with pytest.raises(ProblemError) as raised:
        nlp_data(bad, CONFIG, CAR, N, DS)
    assert str(raised.value) == message


# -- the numbers of a call -----------------------------------------------------------------------------------------
def test_knots_past_the_first_blocked_one_carry_no_corridor_and_no_state_cost():
    risk = np.full((1, N), np.nan)
    risk[0, 10:30] = 0.5
    data = nlp_data(problem(corridor(blocked_from=20), risk_d=risk), CONFIG, CAR, N, DS)
    assert data.open_knots == 20 and data.blocked_knots == N - 20 and open_knots(corridor(blocked_from=20)) == 20
    assert (data.d_lb[20:] == -np.inf).all() and (data.d_ub[20:] == np.inf).all()
    np.testing.assert_array_equal(data.d_lb[:20], -1.0)
    np.testing.assert_array_equal(data.centre, np.where(S < 20, 0.5, 0.0))
    np.testing.assert_array_equal(data.w_open, (S < 20).astype(float))
    assert data.n_risk == 1 and data.risk_w.shape == (CONFIG.max_risk_terms, N)
    np.testing.assert_array_equal(data.risk_w[0], ((S >= 10) & (S < 20)).astype(float))  # none in the tail
    np.testing.assert_array_equal(data.risk_d[0], np.where((S >= 10) & (S < 20), 0.5, 0.0))
    assert not data.risk_w[1:].any()


def test_the_input_bounds_take_the_reference_turn_and_keep_off_the_singularity():
    dpsi = np.linspace(-0.3, 0.3, N - 1)
    data = nlp_data(problem(delta_psi_ref=dpsi), CONFIG, CAR, N, DS)
    u_bar = np.arctan(CAR.lr / DS * dpsi)
    np.testing.assert_array_equal(data.u_bar, u_bar)
    room = math.pi / 2 - CONFIG.phi_max - 0.1
    np.testing.assert_allclose(data.u_hi, np.clip(CAR.u_max - u_bar, -room, room))
    assert (data.u_lo <= data.u_hi).all() and (np.abs(data.u_lo) <= room).all()
    np.testing.assert_allclose(data.curv_psi, 0.5 * (dpsi[:-1] + dpsi[1:]))


def test_the_guess_is_driven_through_the_model_within_the_boxes():
    for previous in (None, _straight_path(0.8)):
        data = nlp_data(problem(previous=previous), CONFIG, CAR, N, DS)
        assert data.guess_d[0] == data.d0 and data.guess_phi[0] == data.phi0
        assert_on_the_model(data.guess_d, data.guess_phi, data.guess_u, DS, CAR.lr)
        assert (data.guess_u >= data.u_lo).all() and (data.guess_u <= data.u_hi).all()
    # towards the previous path at d = 0.8: it ends there
    assert data.guess_d[-1] == pytest.approx(0.8, abs=0.05)
    np.testing.assert_array_equal(data.prev_d, np.full(N, 0.8))
    np.testing.assert_array_equal(data.prev_w, np.ones(N))


def test_a_start_given_is_taken_as_it_is_from_the_ego():
    start = FrenetSolution(status=PathStatus.OPTIMAL, s=S, d=np.full(N, 0.7), phi=np.zeros(N), u=np.full(N - 1, 0.01),
                           alpha=np.zeros(N), cost=0.0, iterations=1, solve_ms=0.0, max_slack=0.0, solver="t")
    data = nlp_data(problem(start=start), CONFIG, CAR, N, DS)
    np.testing.assert_array_equal(data.guess_d, np.r_[0.3, np.full(N - 1, 0.7)])
    np.testing.assert_array_equal(data.guess_u, np.full(N - 1, 0.01))


# -- the model ---------------------------------------------------------------------------------------------------
def test_rollout_is_the_model_s_recurrence():
    u = np.sin(np.arange(N - 1) / 5.0) * 0.1
    d, phi = rollout(0.2, -0.05, u, 0.5, CAR.lr)
    assert d[0] == 0.2 and phi[0] == -0.05 and len(d) == len(phi) == N
    assert_on_the_model(d, phi, u, 0.5, CAR.lr)


def test_tracking_a_step_keeps_within_the_boxes_and_the_curvature_allowance():
    data = nlp_data(problem(ego=EgoFrenet(0.0, 0.0, 0.0, 5.0)), CONFIG, CAR, N, DS)
    target = np.where(S >= 5, 1.5, 0.0)
    u, d, phi = tracked(0.0, 0.0, target, data, CAR, CONFIG, DS)
    assert d[0] == 0.0 and phi[0] == 0.0
    assert_on_the_model(d, phi, u, DS, CAR.lr)
    assert (u >= data.u_lo - 1e-15).all() and (u <= data.u_hi + 1e-15).all()
    heading = phi[:-1] + u
    assert np.abs(np.diff(heading)).max() <= 0.9 * data.curv_kappa * DS + 1e-12  # straight road: ψ̄m = 0
    assert d[-1] == pytest.approx(1.5, abs=0.05)


def test_the_curvature_rows_bound_lies_between_the_steady_turn_and_the_car_s_limit():
    steady = math.sin(CAR.u_max) / CAR.lr
    kappa = curvature_limit(CAR, CONFIG)
    assert steady < kappa < CAR.max_curvature
    assert kappa == pytest.approx(CAR.max_curvature - CONFIG.kappa_margin * (CAR.max_curvature - steady))


# -- the risk rows and the previous path -------------------------------------------------------------------------
def test_nearest_risk_rows_are_kept():
    rows = np.full((4, N), np.nan)
    for i, s_at in enumerate([30, 10, 20, 15]):
        rows[i, s_at : s_at + 5] = 0.0
    kept = nearest_risk_rows(rows, S, EgoFrenet(0.0, 0.0, 0.0, 5.0), 2)
    starts = sorted(int(np.flatnonzero(np.isfinite(r))[0]) for r in kept)
    assert starts == [10, 15]
    assert len(nearest_risk_rows(rows[:2], S, EgoFrenet(0.0, 0.0, 0.0, 5.0), 2)) == 2


def test_a_previous_path_is_usable_only_finite_and_increasing_in_s():
    good = _straight_path(0.5)
    assert usable_path(good)
    assert not usable_path(None)
    assert not usable_path(Path(**{**good.__dict__, "d": np.r_[np.nan, good.d[1:]]}))
    assert not usable_path(Path(**{**good.__dict__, "s": good.s[::-1].copy()}))
    d, phi, u = resample_path(good, S + 100.0)  # held constant beyond its end
    np.testing.assert_array_equal(d, np.full(N, 0.5))
    assert len(u) == N - 1 and not phi.any()


def _straight_path(d: float) -> Path:
    return Path(s=S.copy(), d=np.full(N, d), phi=np.zeros(N), u=np.zeros(N - 1), x=S.copy(), y=np.full(N, d),
                yaw=np.zeros(N), kappa=np.zeros(N))
