"""Tracker cycle: the command of each tick — following the newest path's profile, or a stop when there
is no path, no state, no profile, or the newest path is stale (clock injected)."""

from __future__ import annotations

import numpy as np
import pytest

from common.model import EgoState, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.cycle import StopReason, TrackerCycle

VEHICLE = Vehicle()


def straight(n: int = 101) -> Path:
    s = np.arange(float(n))
    z = np.zeros(n)
    return Path(s=s, d=z, phi=z, u=z[:-1], x=s.copy(), y=z.copy(), yaw=z.copy(), kappa=z.copy())


def ready(stale_after: float = 0.25) -> TrackerCycle:
    tc = TrackerCycle(stale_after)
    tc.configure(VEHICLE, TrackerConfig())
    return tc


EGO = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0)


def test_each_missing_input_is_a_stop_with_its_reason():
    tc = TrackerCycle(0.25)
    assert tc.command(None, 0.0, 0.02).reason == StopReason.NO_PATH
    tc.on_path(straight(), 0.0)
    assert tc.command(None, 0.1, 0.02).reason == StopReason.NO_STATE  # no vehicle params yet
    tc.configure(VEHICLE, TrackerConfig())
    cmd = tc.command(EGO, 0.1, 0.02)
    assert cmd.stop and cmd.reason == StopReason.NO_PROFILE and cmd.speed == 0.0
    assert cmd.accel == pytest.approx(-0.5 * VEHICLE.max_decel)


def test_a_fresh_path_is_followed_and_a_stale_one_stops_the_car():
    tc = ready(0.25)
    tc.on_path(straight(), 10.0)
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    follow = tc.command(EGO, 10.2, 0.02)
    assert not follow.stop and follow.reason == "" and follow.speed == pytest.approx(5.0)
    stale = tc.command(EGO, 10.3, 0.02)
    assert stale.stop and stale.reason == StopReason.STALE_PATH
    assert stale.steer == pytest.approx(follow.steer)  # on the path, as it was followed
    tc.on_path(straight(), 10.3)
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert not tc.command(EGO, 10.32, 0.02).stop


def test_a_commanded_stop_brakes_along_the_newest_path_not_with_the_wheel_held():
    """A car model at 100 Hz follows a path that swerves 2.5 m left round a parked car; the paths stop coming in
    the middle of the swerve (the optimizer dies): the stop is braked along the path, not on the arc of the
    wheel held where it was, which takes the car 0.9 m off the path (across the next lane's edge) before it
    stands."""
    from simulation.world import CarModel, CarState

    s = np.arange(0.0, 80.0, 0.5)
    d = 1.25 * (1.0 - np.cos(np.pi * np.clip((s - 10.0) / 14.0, 0.0, 1.0)))
    phi = np.arctan(np.gradient(d, s))
    swerve = Path(s=s, d=d, phi=phi, u=np.zeros(len(s) - 1), x=s.copy(), y=d.copy(), yaw=phi.copy(),
                  kappa=np.gradient(phi, s))
    tc = ready(0.25)
    car = CarModel(VEHICLE, CarState(x=0.0, y=0.0, yaw=0.0, speed=8.0))
    off, stops, steers = [], 0, set()
    for i in range(800):
        t, st = 0.01 * i, car.state
        ego = EgoState(x=st.x, y=st.y, yaw=st.yaw, speed=st.speed, steer=st.steer, accel=st.accel, stamp=t)
        if i % 10 == 0 and t <= 2.6 + 1e-9:  # the last path at 2.6 s, the car at s ≈ 20, turning back right
            tc.on_path(swerve, t)
            tc.plan(PathStatus.OPTIMAL, None, ego, 8.0, (), ())
        cmd = tc.command(ego, t, 0.01)
        if cmd.stop:
            assert cmd.reason == StopReason.STALE_PATH
            stops += 1
            steers.add(round(cmd.steer, 4))
        car.step(cmd.accel, cmd.steer, 0.01)
        off.append(abs(st.y - float(np.interp(st.x, s, d))))
    assert car.state.speed == pytest.approx(0.0, abs=1e-3) and stops > 100  # it stood, stopped by the cycle
    assert max(off) < 0.25, max(off)  # pure pursuit's corner cut: 0.13 m
    assert len(steers) > 10  # steered through the stop


def test_a_path_planned_from_a_frame_older_than_the_limit_stops_the_car_though_paths_keep_coming():
    """An overloaded pipeline delivers every path in time but each from a frame ever older: the age counts."""
    tc = ready(0.25)
    tc.max_frame_age = 0.5
    tc.on_path(straight(), 10.0, frame_age=0.45)  # 0.45 s from the perception frame to the tracker
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert not tc.command(EGO, 10.04, 0.02).stop  # the frame 0.49 s old
    old = tc.command(EGO, 10.06, 0.02)  # 0.51 s: the path itself only 0.06 s old
    assert old.stop and old.reason == StopReason.OLD_FRAME
    tc.on_path(straight(), 10.1, frame_age=0.6)  # a new path, planned from a frame already too old
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert tc.command(EGO, 10.1, 0.02).reason == StopReason.OLD_FRAME
    tc.on_path(straight(), 10.2, frame_age=0.02)
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert not tc.command(EGO, 10.22, 0.02).stop


def test_a_frame_stamped_ahead_of_this_clock_counts_as_fresh_not_as_younger_than_its_path():
    tc = ready(0.25)
    tc.on_path(straight(), 10.0, frame_age=-3.0)  # the bridge's clock ahead of this host's
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert not tc.command(EGO, 10.2, 0.02).stop
    assert tc.command(EGO, 10.3, 0.02).reason == StopReason.STALE_PATH  # no later than the arrival rule


def test_a_new_path_has_no_profile_until_it_is_planned():
    tc = ready()
    tc.on_path(straight(), 0.0)
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    tc.on_path(straight(), 0.1)
    assert tc.command(EGO, 0.1, 0.02).reason == StopReason.NO_PROFILE


def test_a_stop_profile_at_rest_reads_as_a_stop():
    tc = ready()
    at_rest = EgoState(x=0.0, y=0.0, yaw=0.0, speed=0.0)
    tc.on_path(straight(), 0.0)
    tc.plan(PathStatus.OPTIMAL, 1.0, at_rest, 5.0, (), ())  # the path ends 1 m ahead: within the stop margin
    cmd = tc.command(at_rest, 0.02, 0.02)
    assert cmd.stop and cmd.reason == "stop" and cmd.speed == 0.0


def test_a_yield_stop_that_cannot_end_before_the_swerve_is_driven_in_the_ego_lane():
    """The cycle steers along the profile's held path: a car at 23 m/s whose path swerves round a parked car
    into the next lane, where a car at 30 m/s comes up from 20 m behind, brakes in its lane while that car
    passes, then goes round the parked car (a car model at 100 Hz, the cycle planning at 10 Hz as the car
    moves on)."""
    from common.geometry import box_corners, convex_overlap
    from common.model import FrenetObstacle, ObstacleKind
    from simulation.world import CarModel, CarState

    vehicle = Vehicle(max_decel=8.0, max_speed=30.0)
    s = np.arange(101.0)
    d = np.interp(s, [0.0, 20.0, 40.0, 55.0, 65.0, 100.0], [0.0, 0.0, 2.8, 2.8, 0.0, 0.0])
    phi = np.arctan(np.gradient(d, s))
    swerve = Path(s=s, d=d, phi=phi, u=np.zeros(100), x=s.copy(), y=d.copy(), yaw=phi.copy(), kappa=np.zeros(101))
    box = np.array([[2.5, -1.0], [2.5, 1.0], [-2.5, 1.0], [-2.5, -1.0]])
    parked = FrenetObstacle(id="parked", kind=ObstacleKind.VEHICLE, members=("parked",), s=47.0, d=0.0, heading=0.0,
                            speed=0.0, vs=0.0, vd=0.0, outline=box + (47.0, 0.0), points=box + (47.0, 0.0),
                            footprint=box + (47.0, 0.0), dynamic=False)

    def next_lane(t: float) -> FrenetObstacle:
        s0 = -20.0 + 30.0 * t
        body = np.array([[2.3, -0.95], [2.3, 0.95], [-2.3, 0.95], [-2.3, -0.95]]) + (s0, 3.5)
        tt = np.arange(0.0, 8.0, 0.1)
        return FrenetObstacle(id="next_lane", kind=ObstacleKind.VEHICLE, members=("next_lane",), s=s0, d=3.5,
                              heading=0.0, speed=30.0, vs=30.0, vd=0.0, outline=body, points=body, footprint=body,
                              dynamic=True, prediction=np.c_[tt, s0 + 30.0 * tt, np.full_like(tt, 3.5)])

    tc = TrackerCycle(0.25)
    tc.configure(vehicle, TrackerConfig())
    car = CarModel(vehicle, CarState(x=0.0, y=0.0, yaw=0.0, speed=23.0))
    limit = 0.5 * vehicle.width + 0.5 * 1.9 + TrackerConfig().lateral_clearance
    worst = -np.inf  # the ego's largest y while the car is alongside [m]
    for i in range(600):
        t, st = 0.01 * i, car.state
        ego = EgoState(x=st.x, y=st.y, yaw=st.yaw, speed=st.speed, steer=st.steer, accel=st.accel, stamp=t)
        if i % 10 == 0:
            tc.on_path(swerve, t)
            tc.plan(PathStatus.OPTIMAL, None, ego, 23.0, [next_lane(t)], [parked])
        cmd = tc.command(ego, t, 0.01)
        other = next_lane(t)
        if abs(other.s - st.x) < 0.5 * vehicle.length + 2.3:
            worst = max(worst, st.y)
        body = box_corners(st.x, st.y, st.yaw, vehicle.length, vehicle.width)
        assert not convex_overlap(body, parked.footprint) and not convex_overlap(body, other.footprint), t
        car.step(cmd.accel, cmd.steer, 0.01)
    assert np.isfinite(worst) and worst <= 3.5 - limit + 0.1  # 0.1 m: pure pursuit's overshoot
    assert car.state.x > 47.0  # past the parked car by the end


def test_lockstep_join_answers_a_step_once_and_a_frame_step_only_with_its_path_and_obstacles():
    from services.tracker.cycle import LockstepJoin

    join: LockstepJoin[str, str, str] = LockstepJoin(cache=2)
    assert join.ready() is None  # nothing to answer
    join.state("s0", frame=0)
    join.path(0, "p0")
    assert join.ready() is None  # its obstacles are not in yet
    join.scene(0, "o0")
    assert join.ready() == ("s0", ("p0", "o0"))
    assert join.ready() is None  # answered once
    join.state("s1", frame=None)
    assert join.ready() == ("s1", None)  # no frame at this step: at once
    join.scene(1, "o1")  # the other key first
    join.state("s5", frame=1)
    assert join.ready() is None
    join.path(1, "p1")
    assert join.ready() == ("s5", ("p1", "o1"))
    for c in (2, 3, 4):
        join.path(c, f"p{c}")
    assert list(join.paths) == [3, 4]  # the cache keeps the newest cycles
