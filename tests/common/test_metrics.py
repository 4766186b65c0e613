"""Run metrics (DESIGN §6) on hand-computed trajectories along a straight reference (d = y)."""

import math

import numpy as np
import pytest

from common.frenet import ReferencePath
from common.geometry import box_corners
from common.metrics import ObstacleFootprint, PlannerStats, RunLog, SideSwitches, evaluate
from common.model import Partition
from common.scenario import parse_scenario

STATS = PlannerStats(cycles=0, plan_ms_p50=0.0, plan_ms_max=0.0, fallbacks=0)
REF = ReferencePath([[0.0, 0.0], [200.0, 0.0]])


def _scenario(goal: float = 50.0, time_limit: float = 60.0):
    return parse_scenario({
        "format": "fcp-scenario/1", "name": "metrics", "reference_path": {"waypoints": [[0, 0], [200, 0]]},
        "road": {"right_limit": -2.5, "left_limit": 5.0},
        "ego": {"start": {"s": 0, "d": 0}, "vehicle": {"length": 4.0, "width": 2.0}},
        "obstacles": [], "goal": {"s": goal}, "time_limit": time_limit,
    })


def _log(t, x, y, yaw, v, obstacles=None, cycle=None) -> RunLog:
    log = RunLog()
    n = len(t)
    for i in range(n):
        log.add(float(t[i]), float(x[i]), float(y[i]), float(yaw[i]), float(v[i]),
                obstacles[i] if obstacles is not None else [], True if cycle is None else bool(cycle[i]))
    return log


def _car(x: float, y: float, yaw: float = 0.0, kind: str = "vehicle") -> ObstacleFootprint:
    return ObstacleFootprint("o", kind, box_corners(x, y, yaw, 4.0, 2.0))


def test_constant_speed_straight_line_has_zero_comfort_metrics():
    t = np.arange(0.0, 12.0, 0.1)
    log = _log(t, 5.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 5.0))
    r = evaluate(log, _scenario(goal=50.0), REF, "x", STATS)
    m = r.metrics
    assert m.max_delta_yaw == 0.0 and m.avg_delta_yaw == 0.0
    assert m.acc_min == pytest.approx(0.0, abs=1e-9) and m.acc_max == pytest.approx(0.0, abs=1e-9)
    assert m.jerk_min == pytest.approx(0.0, abs=1e-6) and m.jerk_max == pytest.approx(0.0, abs=1e-6)
    assert m.ang_acc_max == 0.0 and m.ang_jerk_max == 0.0
    assert m.avg_path_deviation == pytest.approx(0.0, abs=1e-9)
    # x = 5 t passes s = 50 at t = 10.0 (the first sample at or beyond the goal)
    assert r.reached_goal and r.completion_time == pytest.approx(10.0)
    assert r.passed and not r.collision and not r.left_road


def test_yaw_sequence_gives_hand_computed_deltas_and_angular_derivatives():
    # yaw 0, 0.1, 0.3, 0.6, 1.0 one second apart: Δyaw 0.1, 0.2, 0.3, 0.4 → max 0.4, mean 0.25;
    # yaw rate 0.1..0.4 → angular acceleration 0.1 each second; angular jerk 0.
    t = np.arange(5.0)
    yaw = np.array([0.0, 0.1, 0.3, 0.6, 1.0])
    log = _log(t, t, np.zeros(5), yaw, np.ones(5))
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert m.max_delta_yaw == pytest.approx(0.4)
    assert m.avg_delta_yaw == pytest.approx(0.25)
    assert m.ang_acc_max == pytest.approx(0.1)
    assert m.ang_jerk_max == pytest.approx(0.0, abs=1e-12)


def test_cubic_yaw_gives_constant_angular_jerk():
    # yaw = t³/60 sampled at 1 s: differences (3k²+3k+1)/60, then 6(k+1)/60, then 6/60 → angular jerk 0.1
    t = np.arange(6.0)
    log = _log(t, t, np.zeros(6), t**3 / 60.0, np.ones(6))
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert m.ang_jerk_max == pytest.approx(0.1)
    assert m.ang_acc_max == pytest.approx(0.4)
    assert m.max_delta_yaw == pytest.approx(61 / 60)


def test_yaw_crossing_pi_is_not_a_jump():
    t = np.arange(3.0)
    yaw = np.array([np.pi - 0.05, -np.pi + 0.05, -np.pi + 0.15])  # +0.1 then +0.1 through ±π
    log = _log(t, -t, np.zeros(3), yaw, np.ones(3))
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert m.max_delta_yaw == pytest.approx(0.1)
    assert m.ang_acc_max == pytest.approx(0.0, abs=1e-9)


def test_speed_ramp_gives_hand_computed_acceleration_and_jerk():
    # speeds 0, 1, 3, 3, 2 at 0.5 s: acc 2, 4, 0, −2 m/s²; jerk (4−2)/0.5 = 4, −8, −4 m/s³
    t = 0.5 * np.arange(5)
    v = np.array([0.0, 1.0, 3.0, 3.0, 2.0])
    log = _log(t, np.zeros(5), np.zeros(5), np.zeros(5), v)
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert (m.acc_min, m.acc_max) == pytest.approx((-2.0, 4.0))
    assert (m.jerk_min, m.jerk_max) == pytest.approx((-8.0, 4.0))


def test_comfort_metrics_use_only_cycle_samples():
    # a 50 Hz log where the speed jumps between cycle samples: only the 10 Hz samples count
    t = np.arange(0.0, 1.0, 0.02)
    cycle = np.isclose((t / 0.1) % 1.0, 0.0, atol=1e-6) | np.isclose((t / 0.1) % 1.0, 1.0, atol=1e-6)
    v = np.where(cycle, 1.0, 7.0)
    yaw = np.where(cycle, 0.0, 0.5)
    log = _log(t, t, np.zeros_like(t), yaw, v, cycle=cycle)
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert m.acc_min == pytest.approx(0.0) and m.acc_max == pytest.approx(0.0)
    assert m.max_delta_yaw == pytest.approx(0.0)


def test_path_deviation_is_mean_abs_d():
    t = np.arange(4.0)
    y = np.array([0.0, 1.0, -2.0, 3.0])
    log = _log(t, t, y, np.zeros(4), np.ones(4))
    m = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).metrics
    assert m.avg_path_deviation == pytest.approx(1.5)


def test_obstacle_distances_are_footprint_gaps_to_the_nearest_vehicle():
    # ego 4 × 2 at (0, 0); a car 4 × 2 ahead with its rear 3 m, then 1 m, from the ego's front;
    # a pedestrian closer than both is not a vehicle and does not count
    t = np.arange(2.0)
    ped = _car(0.0, 2.5, kind="pedestrian")
    obstacles = [[_car(2.0 + 3.0 + 2.0, 0.0), _car(20.0, 0.0), ped], [_car(2.0 + 1.0 + 2.0, 0.0), ped]]
    log = _log(t, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), obstacles)
    r = evaluate(log, _scenario(goal=100.0), REF, "x", STATS)
    assert r.metrics.min_obstacle_distance == pytest.approx(1.0)
    assert r.metrics.avg_obstacle_distance == pytest.approx(2.0)
    assert not r.collision


def test_lateral_gap_distance_and_collision():
    t = np.arange(3.0)
    # side by side: 0.5 m gap, then overlapping by 0.1 m, then clear again
    obstacles = [[_car(0.0, 2.5)], [_car(0.0, 1.9)], [_car(0.0, 3.0)]]
    log = _log(t, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), obstacles)
    r = evaluate(log, _scenario(goal=100.0), REF, "x", STATS)
    assert r.collision and not r.passed
    assert r.metrics.min_obstacle_distance == 0.0
    assert r.metrics.avg_obstacle_distance == pytest.approx((0.5 + 0.0 + 1.0) / 3)


def test_the_first_collision_is_reported_with_what_and_where_whatever_the_outline():
    # a pentagon (another outline size: its own batch) touches the ego at t = 2, a car at t = 3 and 4; a car
    # clear at t = 1; the ego drives 1 m/s along d = 0.3 — the first is the pentagon's, then without it the car's
    t = np.arange(5.0)
    pentagon = ObstacleFootprint("ped", "pedestrian", np.array([[2.0, 0.0], [2.6, 0.4], [2.4, 1.0], [1.6, 1.0],
                                                                [1.4, 0.4]]))
    car = ObstacleFootprint("car_1", "vehicle", box_corners(6.0, 2.0, 0.0, 4.0, 2.0))
    far = ObstacleFootprint("car_1", "vehicle", box_corners(30.0, 0.0, 0.0, 4.0, 2.0))
    obstacles = [[far], [far], [far, pentagon], [car], [car]]
    x = t.copy()
    log = _log(t, x, np.full(5, 0.3), np.zeros(5), np.ones(5), obstacles)
    hit = evaluate(log, _scenario(goal=100.0), REF, "x", STATS).first_collision
    assert hit is not None and (hit.t, hit.obstacle, hit.kind) == (2.0, "ped", "pedestrian")
    assert hit.s == pytest.approx(2.0) and hit.d == pytest.approx(0.3) and hit.speed == 1.0
    obstacles[2] = [far]
    hit = evaluate(_log(t, x, np.full(5, 0.3), np.zeros(5), np.ones(5), obstacles), _scenario(goal=100.0), REF, "x",
                   STATS).first_collision
    assert hit is not None and (hit.t, hit.obstacle, hit.kind) == (3.0, "car_1", "vehicle")
    assert "t=3.00 s with car_1 (vehicle)" in hit.describe()
    assert evaluate(_log(t, x, np.zeros(5), np.zeros(5), np.ones(5), [[far]] * 5), _scenario(goal=100.0), REF, "x",
                    STATS).first_collision is None


def test_a_drive_that_reaches_the_goal_through_a_car_collides_and_fails():
    # 5 m/s along d = 0 to s = 50 at t = 10; a parked car on the line at s = 30 (the ego passes through it)
    t = np.arange(0.0, 12.0, 0.1)
    log = _log(t, 5.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 5.0), [[_car(30.0, 0.0)]] * len(t))
    r = evaluate(log, _scenario(goal=50.0), REF, "x", STATS)
    assert r.reached_goal and not r.left_road
    assert r.collision and not r.passed
    # the ego's front (x + 2) meets the car's rear (30 − 2) at x = 26: t = 5.2
    assert r.first_collision is not None and r.first_collision.t == pytest.approx(5.2)


@pytest.mark.parametrize("side", ["left", "right"])
def test_left_road_when_a_corner_crosses_a_limit(side):
    # the ego is 2 m wide: at y = 4.0 its left edge is at 5.0 = left limit (touching, inside), at 4.1 outside;
    # at y = −1.5 its right edge is at −2.5 = right limit (inside), at −1.6 outside
    edge, beyond = (4.0, 4.1) if side == "left" else (-1.5, -1.6)
    t = np.arange(2.0)
    inside = evaluate(_log(t, np.zeros(2), np.full(2, edge), np.zeros(2), np.zeros(2)), _scenario(), REF, "x", STATS)
    outside = evaluate(_log(t, np.zeros(2), np.array([0.0, beyond]), np.zeros(2), np.zeros(2)), _scenario(), REF,
                       "x", STATS)
    assert not inside.left_road
    assert outside.left_road and not outside.passed


def test_goal_not_reached_within_the_log_means_no_completion_time():
    t = np.arange(0.0, 5.0, 0.1)
    log = _log(t, 2.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 2.0))
    r = evaluate(log, _scenario(goal=50.0), REF, "x", STATS)
    assert r.completion_time is None and not r.reached_goal and not r.passed


def test_completion_is_measured_from_the_first_sample():
    t = 3.0 + np.arange(0.0, 4.0, 0.5)
    log = _log(t, 10.0 * (t - 3.0), np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0))
    r = evaluate(log, _scenario(goal=20.0, time_limit=5.0), REF, "x", STATS)
    assert r.completion_time == pytest.approx(2.0) and r.reached_goal


def test_goal_reached_at_the_time_limit_counts_despite_clock_drift():
    # 0.02 s steps summed 2250 times overshoot 45 s by ~1e-12 s, as the simulated clock does
    t = np.cumsum(np.r_[0.0, np.full(2250, 0.02)])
    assert t[-1] > 45.0
    x = np.where(t >= t[-1], 50.0, 0.0)
    log = _log(t, x, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
    r = evaluate(log, _scenario(goal=50.0, time_limit=45.0), REF, "x", STATS)
    assert r.completion_time == pytest.approx(45.0) and r.reached_goal
    late = evaluate(_log(t + 0.0, np.where(t >= t[-1], 50.0, 0.0), np.zeros_like(t), np.zeros_like(t),
                         np.zeros_like(t)), _scenario(goal=50.0, time_limit=44.9), REF, "x", STATS)
    assert not late.reached_goal



def test_a_goal_region_is_reached_only_inside_its_s_range_time_window_and_speed_interval():
    # CommonRoad's goals (fcp-scenario/2): s 40..60 m, t 8..12 s, speed 3..6 m/s
    sc = parse_scenario({
        "format": "fcp-scenario/2", "name": "region", "reference_path": {"waypoints": [[0, 0], [200, 0]]},
        "road": {"right_limit": -2.5, "left_limit": 5.0},
        "ego": {"start": {"s": 0, "d": 0}, "vehicle": {"length": 4.0, "width": 2.0}}, "obstacles": [],
        "goal": {"s": 40.0, "s_max": 60.0, "time": {"lo": 8.0, "hi": 12.0}, "speed": {"lo": 3.0, "hi": 6.0}},
        "time_limit": 30.0,
    })
    t = np.arange(0.0, 30.0, 0.5)

    def drive(speed: float, x0: float = 0.0) -> object:
        return evaluate(_log(t, x0 + speed * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, speed)), sc,
                        REF, "x", STATS)

    r = drive(5.0)  # s = 40 at t = 8: in the region, the window and the interval at once
    assert r.reached_goal and r.completion_time == pytest.approx(8.0)
    assert not drive(7.0).reached_goal  # s 40..60 at t 5.7..8.6 (in the window from 8), but above 6 m/s
    assert not drive(2.5).reached_goal  # in the interval, in the region from t = 16: after the window
    assert not drive(5.0, x0=25.0).reached_goal  # in the interval, in the region from t = 3 to 7: before the window
    assert not drive(5.0, x0=-60.0).reached_goal  # in the interval, in the region from t = 20: after the window
    assert drive(5.0, x0=-10.0).completion_time == pytest.approx(10.0)  # in all three from t = 10


def _partition(lower=(), upper=(), risk=(), blocked=()) -> Partition:
    return Partition(lower=tuple(lower), upper=tuple(upper), risk=tuple(risk), blocked=tuple(blocked), policy="cost")


def test_side_switches_count_changes_between_lower_and_upper_only():
    counter = SideSwitches()
    for p in (_partition(lower=["a"]), _partition(blocked=["a"], upper=["b"]), _partition(lower=["a"], risk=["b"]),
              _partition(upper=["a", "b"]), _partition(lower=["a"], upper=["b"])):
        counter.add(p)
    # a: lower, (blocked), lower, upper, lower → 2; b: upper, (risk), upper, upper → 0
    assert counter.counts == {"a": 2, "b": 0}


def test_drive_differences_names_every_computed_field_that_differs_and_ignores_wall_clock_ones():
    from common.metrics import drive_differences

    a = {"passed": True, "completion_time": 20.200000000000358, "metrics": {"jerk_max": 1.5},
         "planner_stats": {"cycles": 203, "plan_ms_p50": 6.2, "plan_ms_max": 30.0, "fallbacks": 0},
         "services": None, "clock": "sim"}
    b = {**a, "planner_stats": {**a["planner_stats"], "plan_ms_p50": 35.4, "plan_ms_max": 139.6},
         "services": {"tracker": {"published": 1}}, "run_id": "r", "logs": None}
    assert drive_differences(a, b) == []
    ulp = math.nextafter(a["completion_time"], 0.0)  # one bit off
    c = {**b, "completion_time": ulp, "metrics": {"jerk_max": 1.5, "extra": 0.0}}
    assert drive_differences(a, c) == [f"completion_time: 20.200000000000358 != {ulp!r}", "metrics.extra: None != 0.0"]
    assert drive_differences(a, {**a, "planner_stats": {**a["planner_stats"], "cycles": 202}}) == [
        "planner_stats.cycles: 203 != 202"]


def test_drive_differences_ignores_the_wall_clock_fields_of_each_drive_of_several_planning_problems():
    from common.metrics import drive_differences

    one = {"passed": True, "planner_stats": {"cycles": 20, "plan_ms_p50": 6.2}, "services": None}
    a = {"scenario": "x", "passed": True, "planning_problems": {"1": one, "2": one}, "commonroad": None}
    timed = {**one, "planner_stats": {"cycles": 20, "plan_ms_p50": 9.9}, "services": {"tracker": {"published": 1}}}
    assert drive_differences(a, {**a, "planning_problems": {"1": timed, "2": one}}) == []
    other = {**one, "planner_stats": {"cycles": 21, "plan_ms_p50": 6.2}}
    assert drive_differences(a, {**a, "planning_problems": {"1": one, "2": other}}) == [
        "planning_problems.2.planner_stats.cycles: 20 != 21"]
    # a field of that name elsewhere is computed, and compared
    assert drive_differences({"x": {"services": 1}}, {"x": {"services": 2}}) == ["x.services: 1 != 2"]
