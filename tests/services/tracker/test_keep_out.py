"""Keep-out (`services/tracker/keep_out.py`): a yield to a car in the next lane that the swerve cannot end before is
made in the ego's lane, on the path held out of the car's band; the held car stays held until it comes alongside."""

import os
import sys

import numpy as np

from common.model import ObstacleKind, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.core import SpeedDecision, SpeedProfile, plan_speed

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tracker_helpers import CFG, ego_at, ego_box_overlaps, mover, parked


def lane_change_swerve(n: int = 101) -> Path:
    """Straight lane with a swerve to d = 2.8 m on s ∈ [40, 55] (round a parked car), ramps of 20 and 10 m."""
    s = np.arange(float(n))
    d = np.interp(s, [0.0, 20.0, 40.0, 55.0, 65.0, n - 1.0], [0.0, 0.0, 2.8, 2.8, 0.0, 0.0])
    phi = np.arctan(np.gradient(d, s))
    z = np.zeros(n)
    return Path(s=s, d=d, phi=phi, u=z[:-1], x=s.copy(), y=d.copy(), yaw=phi.copy(), kappa=z.copy())


def test_a_yield_to_a_car_in_the_next_lane_that_cannot_end_before_the_swerve_ends_in_the_ego_lane():
    # the path swerves round a parked car into the next lane, where a car at 16 m/s is 3 m behind the ego at
    # 18 m/s: no stop nor slow-down clears that car (it is alongside wherever the ego could rest in the
    # band), so the yield is the earliest stop, which rests inside the band; the ego must not follow the swerve
    # into the car's side while braking, but brake in its lane short of the parked car
    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    path, parked_car = lane_change_swerve(), parked("parked", s=47.0, d=0.0)
    car = mover("next_lane", s=15.0, d=3.5, vs=16.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    limit = 0.5 * vehicle.width + 0.5 * 1.9 + CFG.lateral_clearance
    p = plan_speed(path, PathStatus.OPTIMAL, ego_at(18.0, x=18.0), 18.0, 18.0, vehicle, None, [car], CFG,
                   static=[parked_car])
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "next_lane" and p.held_for == "next_lane"
    assert p.held_path is not None and float(np.max(p.held_path.d)) <= 3.5 - limit + 1e-9
    assert p.stop_s is not None and not ego_box_overlaps(p.held_path, p.stop_s, parked_car)
    assert float(np.min(p.accel)) >= -vehicle.max_decel - 1e-9
    # driven along the path it returns, in time, the ego is out of the car's band (its width, the ego's, the
    # lateral clearance) whenever the car is alongside; along the swerve it would not be
    t = np.arange(0.0, 8.0, 0.05)
    fin = np.isfinite(p.t)
    s = np.interp(t, p.t[fin], p.s[fin])
    alongside = np.abs(15.0 + 16.0 * t - s) < 0.5 * vehicle.length + 0.5 * 4.6
    assert alongside.any()
    band_edge = 3.5 - limit
    assert np.all(np.interp(s[alongside], p.held_path.s, p.held_path.d) <= band_edge + 1e-9)
    assert np.any(np.interp(s[alongside], path.s, path.d) > band_edge)


def test_a_yield_that_clears_the_next_lane_car_follows_the_path_as_planned():
    # 10 m behind at 26 m/s, the car passes before the ego, stopping in time, gets into its band: the yield
    # clears it, and the path is not held
    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    car = mover("next_lane", s=-10.0, d=3.5, vs=26.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(lane_change_swerve(), PathStatus.OPTIMAL, ego_at(23.0), 0.0, 23.0, vehicle, None, [car], CFG,
                   static=[parked("parked", s=47.0, d=0.0)])
    assert p.decision is SpeedDecision.YIELD and p.clear and p.held_path is None


def test_a_yield_that_rests_before_the_next_lane_car_band_follows_the_path_as_planned():
    # slower, with the car farther back, the ego stops before the swerve enters the car's band: the path is
    # not held
    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    car = mover("next_lane", s=-40.0, d=3.5, vs=20.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(lane_change_swerve(), PathStatus.OPTIMAL, ego_at(12.0), 0.0, 12.0, vehicle, None, [car], CFG,
                   static=[parked("parked", s=47.0, d=0.0)])
    assert p.decision is SpeedDecision.YIELD and p.obstacle_id == "next_lane"
    assert p.held_path is None


def test_the_car_held_out_of_last_cycle_is_held_out_until_it_has_come_alongside():
    # at rest 10 m into the straight before the swerve, the ego need not yield to a car coming up the next
    # lane; held out of its band last cycle, it stays held out while that car has still to come alongside
    # (a yield that lapses into "go first" as the ego rests must not steer it into the car as it passes),
    # and is released once the car is past
    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    path = lane_change_swerve()
    limit = 0.5 * vehicle.width + 0.5 * 1.9 + CFG.lateral_clearance

    def planned(car_s: float, keeping_out: str | None) -> SpeedProfile:
        car = mover("next_lane", s=car_s, d=3.5, vs=26.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
        return plan_speed(path, PathStatus.OPTIMAL, ego_at(0.0, x=10.0), 10.0, 10.0, vehicle, None, [car], CFG,
                          static=[parked("parked", s=47.0, d=0.0)], keeping_out=keeping_out)

    coming = planned(-20.0, "next_lane")
    assert coming.held_for == "next_lane" and coming.held_path is not None
    assert float(np.max(coming.held_path.d)) <= 3.5 - limit + 1e-9
    assert planned(40.0, "next_lane").held_path is None  # past the ego
    assert planned(-20.0, None).held_path is None  # never held out: the decision alone counts


def test_a_car_ahead_in_the_ego_lane_is_never_a_reason_to_hold_the_path_beside_it():
    # the ego 0.2 m left of its lane's centre, a slow car ahead on the centre line, the yield a stop behind it:
    # the car is not beside the ego's lane, so no bound may take the path sideways past it (a bound that did
    # turned the stop into a lane change round a braking lead car)
    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    lead = mover("lead", s=30.0, d=0.0, vs=2.0, vd=0.0, length=4.6, width=1.9, kind=ObstacleKind.VEHICLE)
    p = plan_speed(lane_change_swerve(), PathStatus.OPTIMAL, ego_at(20.0, y=0.2), 0.0, 20.0, vehicle, None, [lead],
                   CFG, static=[parked("parked", s=47.0, d=0.0)], keeping_out="lead")
    assert p.decision is SpeedDecision.YIELD and p.stop_s is not None
    assert p.held_path is None and p.held_for is None
