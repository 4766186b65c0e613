"""Tracker: speed-profile limits, stops, fallback, dynamic-obstacle decisions, and closed-loop control."""

import dataclasses
import itertools
import math
import os
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.model import EgoState, FrenetObstacle, ObstacleKind, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.core import Controller, SpeedDecision, SpeedProfile, plan_speed, project, pure_pursuit_steer
from simulation.world import CarModel, CarState

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tracker_helpers import CFG, HALF_SUM_PED, VEHICLE, circle, ego_at, knot_accels, mover, plan, straight, with_kappa


# -- speed profile: static limits ------------------------------------------------------------
@given(
    kappa=st.lists(st.floats(-0.3, 0.3), min_size=101, max_size=101),
    v0=st.floats(0.0, 12.0),
    cruise=st.floats(1.0, 20.0),
    ego_s=st.floats(0.0, 5.0),
    stop=st.one_of(st.none(), st.floats(10.0, 100.0)),
)
@settings(max_examples=60, deadline=None)
def test_profile_respects_lateral_acceleration_and_accel_limits(kappa, v0, cruise, ego_s, stop):
    path = with_kappa(straight(), kappa)
    # start below every cap so that the first segment is feasible too
    v0 = min(v0, cruise, math.sqrt(CFG.lat_accel_max / max(np.max(np.abs(kappa)), 1e-9)))
    p = plan_speed(path, PathStatus.OPTIMAL, ego_at(v0, x=ego_s), ego_s, cruise, VEHICLE, stop, (), CFG)
    k0 = int(np.searchsorted(path.s, ego_s))
    v = p.v[k0:]
    assert np.all(v >= 0.0)
    assert np.all(v <= min(cruise, VEHICLE.max_speed) + 1e-9)
    assert np.all(v**2 * np.abs(path.kappa[k0:]) <= CFG.lat_accel_max + 1e-9)
    acc = knot_accels(p, path, k0)
    assert np.all(acc <= VEHICLE.max_accel + 1e-9)
    assert np.all(acc >= -(VEHICLE.max_decel if stop is not None else CFG.comfort_decel) - 1e-9)
    assert VEHICLE.max_accel + 1e-9 >= p.accel_at(ego_s) >= -VEHICLE.max_decel - 1e-9
    assert p.speed_at(ego_s) == pytest.approx(v0, abs=1e-6)  # v is interpolated in v², exact to rounding
    if stop is not None and v0**2 / (2 * VEHICLE.max_decel) < stop - CFG.stop_margin - ego_s:
        assert p.decision is SpeedDecision.STOP
        assert p.stop_s <= stop - CFG.stop_margin + 1e-9
        assert np.all(p.v[path.s >= stop - CFG.stop_margin] == 0.0)
        assert np.all(np.isinf(p.t[path.s > p.stop_s]))


def test_cruise_on_a_straight_path():
    p = plan(speed=3.0, cruise=6.0)
    assert p.decision is SpeedDecision.CRUISE
    assert p.v[0] == pytest.approx(3.0) and p.v[-1] == pytest.approx(6.0)
    assert p.v[1] == pytest.approx(math.sqrt(9.0 + 2 * VEHICLE.max_accel))
    # arrival times of constant acceleration, then cruise
    t_ramp = 3.0 / VEHICLE.max_accel
    s_ramp = (36.0 - 9.0) / (2 * VEHICLE.max_accel)
    assert p.t[50] == pytest.approx(t_ramp + (50 - s_ramp) / 6.0, abs=2e-3)  # knots hold a trapezoid


def test_curvature_limits_the_speed():
    p = plan(path=with_kappa(straight(), np.r_[np.zeros(50), np.full(51, 0.1)]), speed=8.0, cruise=8.0)
    assert p.decision is SpeedDecision.CURVE_LIMITED
    assert p.v[60] == pytest.approx(math.sqrt(CFG.lat_accel_max / 0.1))
    assert p.v[10] == pytest.approx(8.0)
    assert np.min(knot_accels(p, straight())) >= -CFG.comfort_decel - 1e-9


def test_stops_before_a_blocked_corridor_with_margin():
    p = plan(speed=5.0, cruise=5.0, stop_s=40.0)
    assert p.decision is SpeedDecision.STOP
    assert p.stop_s == pytest.approx(38.0)
    assert np.all(p.v[p.s >= 38.0] == 0.0) and p.v[37] > 0.0
    assert np.min(knot_accels(p, straight())) >= -CFG.comfort_decel - 1e-9  # comfort suffices


def test_a_close_stop_brakes_harder_than_comfort_but_within_max_decel():
    p = plan(speed=10.0, cruise=10.0, stop_s=22.0)  # 20 m to stop from 10 m/s: 2.5 m/s²
    assert p.stop_s == pytest.approx(20.0)
    decel = -np.min(knot_accels(p, straight()))
    assert decel == pytest.approx(2.5, rel=1e-6)
    assert p.speed_at(0.0) == pytest.approx(10.0)


def test_a_stop_out_of_reach_stops_as_soon_as_max_decel_allows():
    p = plan(speed=12.0, cruise=12.0, stop_s=5.0)
    reach = 12.0**2 / (2 * VEHICLE.max_decel)  # 18 m
    assert reach <= p.stop_s < reach + 1.0
    assert -np.min(knot_accels(p, straight())) <= VEHICLE.max_decel + 1e-9


def test_a_fallback_path_is_followed_only_to_rest_at_comfort_decel():
    p = plan(speed=3.0, cruise=8.0, status=PathStatus.FALLBACK, path=straight(41))
    assert p.decision is SpeedDecision.FALLBACK
    brake = 3.0**2 / (2.0 * CFG.comfort_decel)  # 2.25 m
    assert p.stop_s is not None and brake - 1.0 <= p.stop_s <= brake  # the knot at or before it
    assert np.max(p.v) <= 3.0 + 1e-9
    assert np.all(p.v[p.s >= p.stop_s] == 0.0)
    assert -np.min(knot_accels(p, straight(41))) <= VEHICLE.max_decel + 1e-9


def test_a_stopped_ego_on_a_fallback_path_stays_stopped():
    p = plan(speed=0.0, cruise=8.0, status=PathStatus.FALLBACK, path=straight(41))
    assert p.decision is SpeedDecision.FALLBACK
    assert np.all(p.v == 0.0)


def test_from_above_cruise_it_slows_at_comfort_decel():
    p = plan(speed=8.0, cruise=4.0)
    assert p.speed_at(0.0) == pytest.approx(8.0)
    acc = knot_accels(p, straight())
    assert acc[0] == pytest.approx(-CFG.comfort_decel)
    assert acc.min() >= -CFG.comfort_decel - 1e-9
    assert p.v[12] == pytest.approx(4.0)  # (64 − 16)/(2·2) = 12 m later


# -- speed profile: dynamic obstacles ---------------------------------------------------------
def test_crossing_pedestrian_on_the_path_when_the_ego_arrives_makes_it_yield_and_stop_before():
    ped = mover("ped", s=20.0, d=-3.0, vs=0.0, vd=0.5)  # in the ego's band from 2.7 s to beyond the horizon
    p = plan(speed=5.0, cruise=5.0, dynamic=[ped])
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "ped"
    assert p.stop_s <= 20.0 - HALF_SUM_PED - CFG.stop_margin + 1e-9
    assert np.all(p.v[p.s >= p.stop_s] == 0.0)
    nominal = plan(speed=5.0, cruise=5.0)
    assert p.cost > nominal.cost


def test_faster_crossing_pedestrian_is_let_through_by_slowing():
    ped = mover("ped", s=20.0, d=-3.0, vs=0.0, vd=1.0)  # in the band 1.35–4.65 s
    p = plan(speed=5.0, cruise=5.0, dynamic=[ped])
    assert p.decision is SpeedDecision.YIELD
    band_exit = (3.0 + (VEHICLE.width + 0.5) / 2 + CFG.lateral_clearance) / 1.0
    assert float(np.interp(20.0 - HALF_SUM_PED, p.s, p.t)) > band_exit  # reaches the crossing after it left
    assert np.max(p.v[p.s > 10.0]) < 5.0


def test_pedestrian_that_has_left_before_the_ego_arrives_is_passed():
    ped = mover("ped", s=20.0, d=0.5, vs=0.0, vd=1.5)  # leaves the band after 0.8 s; the ego needs > 2 s
    p = plan(speed=5.0, cruise=5.0, dynamic=[ped])
    assert p.decision is SpeedDecision.PASS and p.obstacle_id == "ped"
    np.testing.assert_allclose(p.v, 5.0)


def test_oncoming_car_in_the_other_lane_is_no_conflict():
    car = mover("onc", s=60.0, d=3.5, vs=-7.0, vd=0.0, length=4.8, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan(speed=5.0, cruise=5.0, dynamic=[car])
    assert p.decision is SpeedDecision.CRUISE and p.obstacle_id is None
    np.testing.assert_allclose(p.v, 5.0)


def test_oncoming_car_in_the_ego_lane_makes_it_stop():
    car = mover("onc", s=60.0, d=0.0, vs=-7.0, vd=0.0, length=4.8, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan(speed=5.0, cruise=5.0, dynamic=[car])
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "onc"
    assert p.stop_s is not None and p.stop_s < 10.0


def test_path_deviation_matters_for_the_lateral_separation():
    car = mover("onc", s=60.0, d=3.5, vs=-7.0, vd=0.0, length=4.8, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan(path=straight(d=3.0), speed=5.0, cruise=5.0, dynamic=[car])  # the path borrows the oncoming lane
    assert p.decision is SpeedDecision.YIELD


def test_dynamic_obstacle_without_prediction_is_extrapolated():
    ped = mover("ped", s=20.0, d=-3.0, vs=0.0, vd=0.5)
    bare = FrenetObstacle(**{**ped.__dict__, "prediction": None})
    assert plan(dynamic=[bare]).decision is SpeedDecision.YIELD


# -- control -------------------------------------------------------------------------------
@given(x=st.floats(-5.0, 105.0), y=st.floats(-4.0, 4.0))
@settings(max_examples=50, deadline=None)
def test_projection_on_a_straight_path(x, y):
    foot = project(straight(), x, y)
    assert foot.s == pytest.approx(x, abs=1e-9)
    assert foot.offset == pytest.approx(y, abs=1e-9)


def closed_loop(path, start: CarState, seconds: float, cruise: float, profile: SpeedProfile | None = None,
                accel_bias: float = 0.0):
    """Car at 100 Hz, tracker at 10 Hz (re-planning the speed each cycle unless a profile is given)."""
    car = CarModel(VEHICLE, start)
    ctl = Controller(VEHICLE, CFG)
    log = []
    for i in range(round(seconds / 0.01)):
        s = car.state
        if i % 10 == 0:
            ego = EgoState(x=s.x, y=s.y, yaw=s.yaw, speed=s.speed, steer=s.steer, accel=s.accel, stamp=s.t)
            foot = project(path, s.x, s.y)
            prof = profile or plan_speed(path, PathStatus.OPTIMAL, ego, foot.s, cruise, VEHICLE, None, (), CFG)
            cmd = ctl.step(ego, path, prof, 0.1)
            log.append((foot.s, foot.offset, s.speed, cmd.steer))
        car.step(cmd.accel + accel_bias, cmd.steer, 0.01)
    return np.array(log)


def test_pure_pursuit_converges_from_a_1m_offset_without_growing_oscillation():
    log = closed_loop(straight(201), CarState(x=0.0, y=1.0, yaw=0.0, speed=5.0), 12.0, cruise=5.0)
    s, off = log[:, 0], log[:, 1]
    assert log[0, 3] < 0.0  # left of the path: steer right
    assert np.all(np.abs(off[s > 30.0]) < 0.1)
    assert np.abs(off[s > 15.0]).max() < 0.1
    # successive peaks of |d| between zero crossings shrink
    crossings = np.flatnonzero(np.diff(np.sign(off)) != 0)
    peaks = [np.abs(seg).max() for seg in np.split(off, crossings + 1) if seg.size]
    assert all(b < a for a, b in itertools.pairwise(peaks))
    assert -off.min() < 0.1  # overshoot
    # smooth steering: feeding the measured slip angle back instead alternates δ by > 0.1 rad per cycle
    assert np.abs(np.diff(log[:, 3])).max() < 0.1


def test_follows_a_circle_of_radius_20m_with_bounded_error():
    log = closed_loop(circle(20.0), CarState(x=0.0, y=0.0, yaw=0.0, speed=5.0), 18.0, cruise=5.0)
    s, off = log[:, 0], log[:, 1]
    assert s[-1] > 80.0
    assert np.abs(off).max() < 0.15
    assert np.abs(off[s > 20.0]).max() < 0.05
    beta = math.asin(VEHICLE.lr / 20.0)
    steady = math.atan(math.tan(beta) * VEHICLE.wheelbase / VEHICLE.lr)
    assert np.median(log[s > 20.0, 3]) == pytest.approx(steady, rel=0.05)


def test_pid_reaches_the_profile_speed_from_rest():
    log = closed_loop(straight(301), CarState(x=0.0, y=0.0, yaw=0.0, speed=0.0), 8.0, cruise=8.0)
    speed = log[:, 2]
    # the acceleration ramps up at jerk_max to max_accel (commands every 0.1 s: half a step ahead)
    t_ramp = VEHICLE.max_accel / CFG.jerk_max
    ramp = 0.5 * CFG.jerk_max * t_ramp**2 + VEHICLE.max_accel * (2.0 - t_ramp)
    assert speed[20] == pytest.approx(ramp, abs=0.15)
    assert np.all(np.diff(speed) <= VEHICLE.max_accel * 0.1 + 1e-9)
    assert np.all(np.abs(speed[60:] - 8.0) < 0.1)


def test_pid_integrator_removes_a_steady_bias():
    path = straight(1001)
    n = len(path.s)
    flat = SpeedProfile(s=path.s, l=path.s, v=np.full(n, 8.0), t=path.s / 8.0, accel=np.zeros(n), decision=SpeedDecision.CRUISE)
    start = CarState(x=0.0, y=0.0, yaw=0.0, speed=8.0)
    log = closed_loop(path, start, 60.0, cruise=8.0, profile=flat, accel_bias=-0.4)
    speed = log[:, 2]
    assert 8.0 - speed[50] > 0.1  # the bias shows at first (P only would keep 0.4/kp = 0.4 m/s)
    assert abs(speed[-1] - 8.0) < 0.05


def test_steering_saturates_and_turns_towards_a_target_behind():
    path = straight()
    ego = ego_at(5.0, x=10.0, y=0.0, yaw=math.pi - 0.1)  # facing backwards, slightly right of reverse
    delta = pure_pursuit_steer(ego, path, VEHICLE, CFG)
    assert abs(delta) == pytest.approx(VEHICLE.max_steer)


def test_scaled_config_scales_lengths_only():
    small = CFG.scaled(0.1)
    assert small.stop_margin == pytest.approx(0.2) and small.lookahead_min == pytest.approx(0.3)
    assert small.lateral_clearance == pytest.approx(0.05)
    assert small.lat_accel_max == CFG.lat_accel_max and small.time_gap == CFG.time_gap


# -- yielding before a conflict on the path ---------------------------------------------------------
def detour(n: int = 121) -> Path:
    """Straight lane with a detour to d = 1.75 m on s ∈ [40, 60] (around a parked car), ramps of 10 m."""
    s = np.arange(float(n))
    d = np.interp(s, [0.0, 30.0, 40.0, 60.0, 70.0, n - 1.0], [0.0, 0.0, 1.75, 1.75, 0.0, 0.0])
    z = np.zeros(n)
    return Path(s=s, d=d, phi=z, u=z[:-1], x=s.copy(), y=d.copy(), yaw=z.copy(), kappa=z.copy())


def oncoming(s: float = 110.0) -> FrenetObstacle:
    # its 10 s prediction ends at s = 70, past the detour: the meeting lies beyond the prediction
    return mover("onc", s=s, d=3.5, vs=-4.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE, horizon=10.0)


def test_oncoming_car_beyond_the_prediction_makes_it_wait_before_the_detour_not_inside_it():
    path = detour()
    limit = 0.5 * VEHICLE.width + 0.5 * 1.9 + CFG.lateral_clearance
    band_start = float(path.s[np.flatnonzero(np.abs(path.d - 3.5) < limit)[0]])  # where the path enters its lane
    p = plan_speed(path, PathStatus.OPTIMAL, ego_at(5.0, x=15.0), 15.0, 5.0, VEHICLE, None, [oncoming()], CFG)
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "onc"
    assert p.stop_s is not None and 20.0 < p.stop_s <= band_start - CFG.stop_margin + 1e-9
    assert np.all(p.v[p.s >= p.stop_s] == 0.0)


def test_a_committed_yield_stop_does_not_move_on_with_the_path():
    from services.tracker.core import SpeedPlanner

    planner = SpeedPlanner(VEHICLE, CFG)
    first = planner.plan(detour(), PathStatus.OPTIMAL, ego_at(5.0, x=15.0), 15.0, 5.0, None, [oncoming()])
    assert first.decision is SpeedDecision.YIELD and first.stop_s is not None
    # the next path leaves the lane 4 m later (it starts its detour where the ego now is)
    later = detour()
    shifted = np.interp(later.s - 4.0, later.s, later.d)
    later = Path(s=later.s, d=shifted, phi=later.phi, u=later.u, x=later.x, y=shifted, yaw=later.yaw, kappa=later.kappa)
    second = planner.plan(later, PathStatus.OPTIMAL, ego_at(4.5, x=17.0), 17.0, 5.0, None, [oncoming(109.6)])
    assert second.decision is SpeedDecision.YIELD and second.stop_s is not None
    assert second.stop_s <= first.stop_s + 1e-9
    # once it has passed, the ego goes
    gone = planner.plan(detour(), PathStatus.OPTIMAL, ego_at(0.0, x=first.stop_s), first.stop_s, 5.0, None,
                        [oncoming(first.stop_s - 10.0)])
    assert gone.decision is not SpeedDecision.YIELD and gone.v[-1] > 0.0


def test_a_committed_yield_stop_does_not_walk_back_as_the_knots_move_with_the_ego():
    # each cycle's path has its knots 1 m apart from where the ego is (as the PO's grid has), so the
    # rest point, the last knot before the line, lies up to 1 m short of it; keeping that rest point as
    # the committed line walked the stop back each cycle (0.4 m a cycle here), towards a hard brake
    from services.tracker.core import SpeedPlanner

    planner = SpeedPlanner(VEHICLE, CFG)
    stops = []
    for i in range(15):
        ego_s = 15.0 + 0.37 * i  # the ego crawls on; the oncoming car is still far off
        base = detour()
        s = ego_s + base.s
        d = np.interp(s, base.s, base.d)
        path = Path(s=s, d=d, phi=base.phi, u=base.u, x=s.copy(), y=d.copy(), yaw=base.yaw, kappa=base.kappa)
        p = planner.plan(path, PathStatus.OPTIMAL, ego_at(5.0, x=ego_s), ego_s, 5.0, None, [oncoming()])
        assert p.decision is SpeedDecision.YIELD and p.stop_s is not None
        stops.append(p.stop_s)
    # the line and the conflict's entry each snap to a knot: within two knot spacings, and no walk
    assert max(stops) - min(stops) <= 2.0 + 1e-9, np.round(stops, 2)
    assert min(stops[5:]) >= stops[0] - 2.0 and stops[-1] >= stops[5] - 1.0, np.round(stops, 2)


def test_a_car_across_the_path_is_kept_off_by_its_whole_extent_across():
    # a car seen beyond a bend of the path: its Frenet image is 0.4 m along s and 5.1 m across (all of
    # it projects onto the bend), and a car across the path may be turning towards the ego: while it is
    # in the ego's band the ego stays its whole extent across plus its own half-length away along s
    across = mover("beyond_bend", s=30.0, d=-4.0, vs=0.0, vd=0.5, length=0.4, width=5.1,
                   kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0), 0.0, 5.0, VEHICLE, None, [across], CFG)
    assert p.decision is SpeedDecision.YIELD
    reached = np.isfinite(p.t) & (p.t <= 8.0)  # the crosser's prediction
    in_band = np.abs(-4.0 + 0.5 * p.t) < 0.5 * VEHICLE.width + 0.5 * 5.1 + CFG.lateral_clearance
    near = np.abs(p.s - 30.0) < 5.1 + 0.5 * VEHICLE.length
    assert not np.any(reached & in_band & near), p.s[reached & in_band & near]


def near_lane_oncoming() -> FrenetObstacle:
    """A slow oncoming car (a queue crawling by) whose lateral gap to the ego's straight path lies
    between half the lateral clearance and the whole of it; the ego could stop for it in comfort."""
    gap = 0.5 * VEHICLE.width + 0.5 * 1.9 + 0.75 * CFG.lateral_clearance
    return mover("onc", s=80.0, d=gap, vs=-1.5, vd=0.0, length=4.8, width=1.9, kind=ObstacleKind.VEHICLE)


def test_a_commitment_to_go_first_holds_within_half_the_lateral_clearance():
    car = near_lane_oncoming()
    fresh = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0), 0.0, 5.0, VEHICLE, None, [car], CFG)
    assert fresh.decision is SpeedDecision.YIELD and fresh.obstacle_id == "onc"
    held = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0), 0.0, 5.0, VEHICLE, None, [car], CFG,
                      passing=frozenset({"onc"}))
    # still PASS (not CRUISE), so that the planner keeps the commitment next cycle
    assert held.decision is SpeedDecision.PASS and held.obstacle_id == "onc"
    np.testing.assert_allclose(held.v, 5.0)


def test_going_first_ends_the_yield_it_replaces():
    from services.tracker.core import SpeedPlanner

    planner = SpeedPlanner(VEHICLE, CFG)
    planner.yielding_to, planner.passing = frozenset({"onc"}), frozenset({"onc"})
    planner.stop_lines = {"onc": 30.0}
    for _ in range(3):  # the same frame, three cycles: the decision does not flip
        p = planner.plan(straight(), PathStatus.OPTIMAL, ego_at(5.0), 0.0, 5.0, None, [near_lane_oncoming()])
        assert p.decision is SpeedDecision.PASS
        assert planner.yielding_to == frozenset() and planner.stop_lines == {}
        assert planner.passing == frozenset({"onc"})


def test_a_car_drawing_level_from_behind_in_the_lane_is_no_reason_to_brake():
    # its centre 3 m behind the ego's (the bodies overlap along s), 2 m/s faster, merging into the
    # ego's lane: braking would only let it run into the ego, so the profile keeps cruising
    merger = mover("merger", s=17.0, d=1.0, vs=7.0, vd=-0.5, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0, x=20.0), 20.0, 5.0, VEHICLE, None, [merger], CFG)
    assert p.decision is SpeedDecision.CRUISE and p.stop_s is None
    assert np.all(p.accel >= -1e-9)
    # the same car ahead of the ego is one to yield to
    ahead = mover("merger", s=23.0, d=1.0, vs=3.0, vd=-0.5, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0, x=20.0), 20.0, 5.0, VEHICLE, None, [ahead], CFG)
    assert p.decision is SpeedDecision.YIELD


def test_a_crosser_that_enters_the_band_just_after_the_ego_clears_it_is_yielded_to():
    # a car crossing the path at s = 30 at 4 m/s sideways reaches the ego's band 0.5 s after the ego's
    # tail has passed it: "go first" needs time_gap (1.5 s) of it, laterally as along s, so the ego yields
    car_l, car_w, v = 4.6, 1.9, 5.0
    half_s = 0.5 * VEHICLE.length + 0.5 * car_w  # the car crosses sideways: its width lies along s
    limit = 0.5 * VEHICLE.width + 0.5 * car_l + CFG.lateral_clearance
    t_clear = (30.0 + half_s) / v
    d0 = -(limit + 4.0 * (t_clear + 0.5))
    crosser = mover("crosser", s=30.0, d=d0, vs=0.0, vd=4.0, length=car_w, width=car_l, kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(v), 0.0, v, VEHICLE, None, [crosser], CFG)
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "crosser"
    # 3 s later it is no conflict any more: the same car reaching the band 3.5 s after the ego cleared it
    late = mover("crosser", s=30.0, d=d0 - 12.0, vs=0.0, vd=4.0, length=car_w, width=car_l, kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(v), 0.0, v, VEHICLE, None, [late], CFG)
    assert p.decision in (SpeedDecision.CRUISE, SpeedDecision.PASS)


def test_a_faster_car_behind_in_the_lane_the_path_moves_into_is_let_by():
    # the path leaves the lane for d = 1.75 at s = 40; a car in the next lane (d = 3.5), its centre 6 m
    # behind the ego, 1 m/s faster, would be beside the ego where it moves over: not a follower of the
    # ego's lane, the ego lets it by first
    car = mover("next_lane", s=14.0, d=3.5, vs=6.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(detour(), PathStatus.OPTIMAL, ego_at(5.0, x=20.0), 20.0, 5.0, VEHICLE, None, [car], CFG)
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "next_lane"
    # behind in the ego's own lane, the same car is a follower: no reason to brake
    own = mover("own_lane", s=14.0, d=0.0, vs=6.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(5.0, x=20.0), 20.0, 5.0, VEHICLE, None, [own], CFG)
    assert p.decision is SpeedDecision.CRUISE


# -- comfort: the jerk-limited command stream ---------------------------------------------------------
def command_stream(events, seconds: float, start_speed: float = 6.0, vehicle: Vehicle = VEHICLE,
                   config: TrackerConfig = CFG, cruise=lambda t: 6.0 if t < 4.0 else 9.0, ds: float = 1.0):
    """Commands at 50 Hz on a straight road, the profile replanned at 10 Hz with the blocked s given by
    `events(t, x)`; the car integrates them exactly. Rows: t, commanded accel, speed, emergency, x."""
    path = straight(401, ds=ds)
    car = CarModel(vehicle, CarState(x=0.0, y=0.0, yaw=0.0, speed=start_speed))
    ctl = Controller(vehicle, config)
    rows, profile = [], None
    for i in range(round(seconds * 50)):
        s = car.state
        ego = EgoState(x=s.x, y=s.y, yaw=s.yaw, speed=s.speed, steer=s.steer, accel=s.accel, stamp=s.t)
        if i % 5 == 0:
            stop = events(s.t, s.x)
            profile = plan_speed(path, PathStatus.OPTIMAL, ego, s.x, cruise(s.t), vehicle, stop, (), config)
        cmd = ctl.step(ego, path, profile, 0.02)
        rows.append((s.t, cmd.accel, s.speed, ctl.emergency, s.x))
        car.step(cmd.accel, cmd.steer, 0.02)
    return np.array(rows)


def sudden_stop(ahead: float):
    """A blocked s `ahead` [m] of the ego from 1 s on (an obstacle seen late), fixed once seen."""
    seen: list[float] = []

    def events(t: float, x: float) -> float | None:
        if t >= 1.0 and not seen:
            seen.append(x + ahead)
        return seen[0] if seen else None

    return events, seen


def test_the_command_stream_is_jerk_limited_through_speed_changes_and_a_comfortable_stop():
    # cruise 6 m/s, speed up to 9 m/s at 4 s, a blocked corridor 60 m ahead appears at 8 s
    log = command_stream(lambda t, x: None if t < 8.0 else 60.0 + 8.0 * 9.0, 25.0)
    t, accel, speed, emergency, _ = log.T
    jerk = np.diff(accel) / 0.02
    assert not emergency.any()
    assert jerk.max() <= CFG.jerk_max + 1e-9 and jerk.min() >= -CFG.jerk_min - 1e-9
    assert speed[(t > 6.0) & (t < 8.0)].max() > 8.5  # it did speed up, and
    assert speed[-1] < 0.05  # it did stop


def test_a_sudden_close_stop_is_an_emergency_that_may_exceed_the_comfort_jerk():
    log = command_stream(lambda t, x: None if t < 1.0 else 14.0, 6.0)  # 8 m ahead at 6 m/s, from 1 s on
    _t, accel, speed, emergency, x = log.T
    jerk = np.diff(accel) / 0.02
    assert emergency.any()
    assert jerk.min() < -CFG.jerk_min  # it braked harder than comfort allows …
    assert np.all(jerk[~emergency[1:].astype(bool)] >= -CFG.jerk_min - 1e-9)  # … only while in the emergency
    assert jerk.max() <= CFG.jerk_max + 1e-9
    assert speed[-1] < 0.05
    assert x[-1] < 14.0  # … and rests before the blocked s (it once overran it by 1.1 m)


HARD_BRAKING = Vehicle(max_speed=30.0, max_decel=8.0)  # a CommonRoad car's braking


MUSHR = Vehicle(length=0.44, width=0.27, lf=0.15, lr=0.15, max_steer=0.34, max_speed=1.5, max_accel=2.0, max_decel=2.5)


@pytest.mark.parametrize(("vehicle", "speed", "ahead"), [
    (VEHICLE, 6.0, 7.0), (VEHICLE, 6.0, 8.0), (VEHICLE, 6.0, 10.0), (VEHICLE, 6.0, 15.0),
    # a MuSHR car's whole stop from 0.8 m/s (0.13 m at max_decel) was shorter than the controller's ramp at the
    # full-size comfort jerk; its jerk bounds and thresholds now derive from the car (`TrackerConfig.for_vehicle`)
    (MUSHR, 0.8, 0.3), (MUSHR, 0.8, 0.4), (MUSHR, 0.8, 0.5), (MUSHR, 0.8, 0.8), (MUSHR, 0.8, 1.5),
])
def test_a_stop_seen_late_but_within_max_decel_is_made_before_the_blocked_s(vehicle, speed, ahead):
    # the profile is replanned from the ego's speed every cycle, so the ego never falls 1 m/s behind it: the
    # profile braking well beyond comfort is the emergency
    config = TrackerConfig.for_vehicle(vehicle)
    assert speed**2 / (2.0 * vehicle.max_decel) < ahead  # a stop the car can make
    events, seen = sudden_stop(ahead)
    log = command_stream(events, 8.0, speed, vehicle, config, cruise=lambda t: speed, ds=vehicle.scale)
    _t, accel, v, _emergency, x = log.T
    assert v[-1] < 0.05  # at rest, or creeping up to its rest line
    assert x[-1] < seen[0], f"rests {x[-1] - seen[0]:+.3f} m past the blocked s"
    assert accel.min() >= -vehicle.max_decel - 1e-9


@pytest.mark.parametrize(("speed", "ahead"), [(15.0, 19.0), (20.0, 30.0)])
def test_a_hard_stop_at_speed_is_made_before_the_blocked_s(speed, ahead):
    # about 6.5 m/s² from 15 m/s, 8 m/s² the car's limit: the bound that brings the car to rest at constant jerk,
    # |a| ≤ √(2·jerk_max·v), binds below v = a²/(2·jerk_max), 14 m/s here, and overran these stops by 1.9 and
    # 0.4 m; a stop that must brake beyond comfort now brakes as its profile does, to rest
    config = TrackerConfig.for_vehicle(HARD_BRAKING)
    events, seen = sudden_stop(ahead)
    log = command_stream(events, 5.0, speed, HARD_BRAKING, config, cruise=lambda t: speed)
    _t, accel, v, _emergency, x = log.T
    assert v.min() < 0.05 and x.max() < seen[0], f"reaches {x.max() - seen[0]:+.3f} m past the blocked s"
    assert accel.min() >= -HARD_BRAKING.max_decel - 1e-9


def two_detours(n: int = 121) -> Path:
    """Detours to d = 1.75 m on s ∈ [10, 30] and [60, 80] (parked cars), in the ego's lane between."""
    s = np.arange(float(n))
    d = np.interp(s, [0.0, 5.0, 10.0, 30.0, 35.0, 55.0, 60.0, 80.0, 85.0, n - 1.0],
                  [0.0, 0.0, 1.75, 1.75, 0.0, 0.0, 1.75, 1.75, 0.0, 0.0])
    z = np.zeros(n)
    return Path(s=s, d=d, phi=z, u=z[:-1], x=s.copy(), y=d.copy(), yaw=z.copy(), kappa=z.copy())


def test_an_ego_in_the_first_detour_waits_for_the_oncoming_car_before_the_second_without_a_hard_brake():
    # the car would meet the ego in the second detour; stopping where the ego is (in the first) leaves it in the
    # car's way when it comes by, so the stop at the first entry into its band is no refuge
    car = mover("onc", s=125.0, d=3.5, vs=-6.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE, horizon=10.0)
    path = two_detours()
    p = plan_speed(path, PathStatus.OPTIMAL, ego_at(6.0, x=15.0), 15.0, 6.0, VEHICLE, None, [car], CFG)
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "onc"
    assert p.stop_s is None or 30.0 < p.stop_s <= 60.0 - CFG.stop_margin + 1e-9  # rests in its own lane
    assert np.min(knot_accels(p, path, 15)) >= -CFG.comfort_decel - 1e-9


def test_a_car_that_cut_in_ahead_is_followed_at_its_speed_not_stopped_behind():
    # a slower car in the ego's lane ahead, going its way (a cut-in that has ended): the ego slows to its
    # speed; the yield held on the next cycle must not turn into a stop behind where the car is now
    from services.tracker.core import SpeedPlanner

    planner = SpeedPlanner(VEHICLE, CFG)
    lead = mover("lead", s=18.0, d=0.0, vs=6.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE,
                 horizon=10.0)
    for _ in range(3):
        p = planner.plan(straight(), PathStatus.OPTIMAL, ego_at(10.0), 0.0, 10.0, None, [lead])
        assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "lead"
        assert p.stop_s is None  # the committed yield once rested behind the car's present place
        assert p.speed_at(60.0) == pytest.approx(6.0, abs=0.05)  # its speed, among the slow-down candidates
    # closer than follow_headway behind it, its speed would keep the gap that short: the ego falls back
    close = mover("lead", s=10.0, d=0.0, vs=6.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE,
                  horizon=10.0)
    assert 10.0 - 2.3 - 0.5 * VEHICLE.length < CFG.follow_headway * 6.0
    p = SpeedPlanner(VEHICLE, CFG).plan(straight(), PathStatus.OPTIMAL, ego_at(10.0), 0.0, 10.0, None, [close])
    assert p.decision is SpeedDecision.YIELD and p.speed_at(60.0) < 6.0 - 0.5


def test_a_car_merging_in_behind_the_ego_is_a_follower():
    # centre 6 m behind the ego's, 1 m/s faster, in the next lane now and in the ego's lane where its
    # prediction ends (a lane change of 3.5 m): braking would only let it run into the ego
    t = np.arange(0.0, 10.0 + 1e-9, 0.1)
    merger = mover("merger", s=14.0, d=3.5, vs=11.0, vd=-1.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    merger = dataclasses.replace(merger, prediction=np.c_[t, 14.0 + 11.0 * t, np.maximum(3.5 - 1.0 * t, 0.0)])
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(10.0, x=20.0), 20.0, 10.0, VEHICLE, None, [merger], CFG)
    assert p.decision is SpeedDecision.CRUISE and np.all(p.accel >= -1e-9)
    # the same car staying in the next lane, with the path moving over into it, is still one to let by
    stays = dataclasses.replace(merger, vd=0.0, prediction=np.c_[t, 14.0 + 11.0 * t, np.full_like(t, 3.5)])
    over = straight()
    d = np.interp(over.s, [25.0, 45.0], [0.0, 3.5])
    over = dataclasses.replace(over, d=d, y=d.copy())
    p = plan_speed(over, PathStatus.OPTIMAL, ego_at(10.0, x=20.0), 20.0, 10.0, VEHICLE, None, [stays], CFG)
    assert p.decision is SpeedDecision.YIELD


def test_a_hard_brake_the_profile_no_longer_needs_is_let_off_quickly():
    # braking at max_decel, then the profile cruises again (the cut-in braked for is followed): the command
    # rises at brake_release_jerk to comfort_decel, then at jerk_max
    ctrl = Controller(VEHICLE, CFG)
    cruise = plan(speed=10.0, cruise=10.0)
    ctrl._accel = -VEHICLE.max_decel
    accel = [ctrl.step(ego_at(10.0), straight(), cruise, 0.02).accel for _ in range(60)]
    rise = np.diff([-VEHICLE.max_decel, *accel]) / 0.02
    assert rise.max() == pytest.approx(CFG.brake_release_jerk, rel=1e-6)
    assert accel[-1] > -CFG.comfort_decel  # in 1.2 s; at jerk_max alone it would still brake at −6.2 m/s²
    # on the way to a stop it stays shaped by the comfort jerk
    ctrl = Controller(VEHICLE, CFG)
    stop = plan(speed=10.0, cruise=10.0, stop_s=60.0)
    ctrl._accel = -VEHICLE.max_decel
    accel = [ctrl.step(ego_at(10.0), straight(), stop, 0.02).accel for _ in range(10)]
    assert np.diff([-VEHICLE.max_decel, *accel]).max() / 0.02 <= CFG.jerk_max + 1e-9


def test_a_pace_below_cruise_does_not_slow_the_ego_below_a_car_following_it():
    # a goal window's pace of 5 m/s; a car 6 m behind the ego's centre in its lane at 10 m/s
    follower = mover("behind", s=14.0, d=0.0, vs=10.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE,
                     horizon=10.0)
    alone = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(10.0, x=20.0), 20.0, 12.0, VEHICLE, None, [], CFG,
                       pace=5.0)
    assert alone.speed_at(90.0) == pytest.approx(5.0)
    followed = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(10.0, x=20.0), 20.0, 12.0, VEHICLE, None,
                          [follower], CFG, pace=5.0)
    assert followed.speed_at(90.0) == pytest.approx(10.0)  # the follower's speed, not cruise (12 m/s)


def test_the_controller_limits_derive_from_the_vehicle():
    assert TrackerConfig.for_vehicle(Vehicle()) == TrackerConfig()  # the full-size car keeps the tuned defaults
    # CommonRoad's BMW 320i (8 m/s², 50.8 m/s): its a²/v within ±20 % of the full-size car's, the same defaults
    assert TrackerConfig.for_vehicle(Vehicle(max_speed=50.8, max_decel=8.0)) == TrackerConfig()
    assert TrackerConfig.for_vehicle(HARD_BRAKING).jerk_min == pytest.approx(CFG.jerk_min * (64 / 30) / (16 / 15))
    small = TrackerConfig.for_vehicle(MUSHR)
    jerk = (MUSHR.max_decel**2 / MUSHR.max_speed) / (4.0**2 / 15.0)
    for name in ("jerk_max", "jerk_min", "emergency_jerk", "brake_release_jerk"):
        assert getattr(small, name) == pytest.approx(getattr(CFG, name) * jerk)
    assert small.emergency_speed_margin == pytest.approx(CFG.emergency_speed_margin * MUSHR.max_speed / 15.0)
    assert small.stop_margin == pytest.approx(CFG.stop_margin * MUSHR.scale)
    assert small.comfort_decel == CFG.comfort_decel  # a comfort limit, as it is
