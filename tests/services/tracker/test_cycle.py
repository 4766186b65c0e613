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
    assert stale.steer == follow.steer  # the wheel held where it was
    tc.on_path(straight(), 10.3)
    tc.plan(PathStatus.OPTIMAL, None, EGO, 5.0, (), ())
    assert not tc.command(EGO, 10.32, 0.02).stop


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
