"""Where the path must end (`services/tracker/stops.py`), as the speed profile keeps to it: short of the first static
obstacle the ego's footprint along the path would touch, before a BLOCKED path's stop."""

import os
import sys

import numpy as np
import pytest

from common.model import PathStatus
from services.tracker.core import SpeedDecision, plan_speed

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tracker_helpers import CFG, VEHICLE, ego_at, ego_box_overlaps, parked, plan, straight, swerve


def test_a_path_through_a_static_obstacle_stops_short_of_it():
    car = parked("car", s=40.0, d=0.3, heading=0.2)  # near the lane centre, skewed
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(6.0), 0.0, 6.0, VEHICLE, None, (), CFG, static=[car])
    assert p.decision is SpeedDecision.OBSTRUCTED and p.obstacle_id == "car"
    assert p.stop_s is not None
    # at rest the ego's footprint is clear of the car's by at least the stop margin, less a knot
    s_touch = min(s for s in np.arange(0.0, 60.0, 0.01) if ego_box_overlaps(straight(), s, car))
    assert s_touch - CFG.stop_margin - CFG.static_margin - 1.0 <= p.stop_s <= s_touch - CFG.stop_margin
    assert np.all(p.v[p.s >= p.stop_s] == 0.0) and p.speed_at(0.0) == pytest.approx(6.0)


def test_a_path_that_clears_static_obstacles_does_not_stop():
    # a car on the path's lane, swerved around by 2.6 m, and one in the other lane alongside the path
    cars = [parked("ahead", s=40.0, d=-0.2), parked("other_lane", s=70.0, d=3.5)]
    path = swerve()
    assert all(not ego_box_overlaps(path, s, c) for s in np.arange(0.0, 100.0, 0.1) for c in cars)
    p = plan_speed(path, PathStatus.OPTIMAL, ego_at(6.0), 0.0, 6.0, VEHICLE, None, (), CFG, static=cars)
    assert p.decision is SpeedDecision.CRUISE and p.stop_s is None
    assert np.all(p.v[1:] == pytest.approx(6.0))


def test_a_static_obstacle_behind_the_ego_or_beyond_the_path_is_no_reason_to_stop():
    cars = [parked("behind", s=2.0, d=0.0), parked("beyond", s=115.0, d=0.0)]
    p = plan_speed(straight(), PathStatus.OPTIMAL, ego_at(6.0, x=10.0), 10.0, 6.0, VEHICLE, None, (), CFG, static=cars)
    assert p.decision is SpeedDecision.CRUISE


def test_a_blocked_result_stops_before_its_stop_s():
    from common.model import PathResult
    from services.tracker.core import stop_point

    path = straight()
    blocked = PathResult(status=PathStatus.BLOCKED, path=path, cost=0.0, iterations=1, solve_ms=1.0, stop_s=50.0)
    assert stop_point(blocked, None) == 50.0
    assert stop_point(blocked, 60.0) == 50.0 and stop_point(blocked, 45.0) == 45.0
    open_ = PathResult(status=PathStatus.OPTIMAL, path=path, cost=0.0, iterations=1, solve_ms=1.0, stop_s=50.0)
    assert stop_point(open_, None) is None  # a stop_s counts only with the BLOCKED status
    p = plan(speed=6.0, cruise=6.0, stop_s=stop_point(blocked, None), status=PathStatus.BLOCKED)
    assert p.decision is SpeedDecision.STOP
    assert p.stop_s <= 50.0 - CFG.stop_margin + 1e-9 and np.all(p.v[p.s >= p.stop_s] == 0.0)
    # BLOCKED without a stop s: the path is trusted nowhere beyond its end
    p = plan(speed=6.0, cruise=6.0, status=PathStatus.BLOCKED, path=straight(61))
    assert p.decision is SpeedDecision.STOP and p.stop_s <= 60.0 - CFG.stop_margin + 1e-9
