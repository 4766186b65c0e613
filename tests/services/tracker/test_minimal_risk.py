"""The minimal-risk stop on a stale path (services/tracker/minimal_risk.py): each case of the decision, and the
tracker cycle driving it — out of an oncoming car's band where the car can still get out, in place where not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.model import EgoState, FrenetObstacle, ObstacleKind, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.cycle import StopReason, TrackerCycle
from services.tracker.minimal_risk import RestKind, minimal_risk_stop, moved_on, rest_profile
from simulation.world import CarModel, CarState

VEHICLE = Vehicle()
CFG = TrackerConfig()
ONCOMING_D = 3.5  # the oncoming lane's centre [m]
BAND = 0.5 * VEHICLE.width + 0.5 * 1.9 + CFG.lateral_clearance  # an oncoming car's lateral reach [m]


def swerve(n: int = 121, at: float = 20.0, out: float = 2.8, back: float = 40.0, ramp: float = 5.0) -> Path:
    """A straight lane with a swerve to d = `out` (into the oncoming car's band) on [at, back], ramps of `ramp` m."""
    s = np.arange(float(n))
    d = np.interp(s, [0.0, at, at + ramp, back, back + ramp, n - 1.0], [0.0, 0.0, out, out, 0.0, 0.0])
    z = np.zeros(n)
    yaw = np.r_[np.arctan2(np.diff(d), 1.0), 0.0]
    return Path(s=s, d=d, phi=yaw, u=z[:-1], x=s.copy(), y=d.copy(), yaw=yaw, kappa=z.copy())


def car(oid: str, s: float, d: float, vs: float, horizon: float = 10.0, length: float = 4.6) -> FrenetObstacle:
    """A car at (s, d) moving along s at vs [m/s], its constant-velocity prediction over `horizon` [s]."""
    t = np.arange(0.0, horizon + 1e-9, 0.1)
    box = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]]) * (0.5 * length, 0.95) + (s, d)
    return FrenetObstacle(id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=s, d=d, heading=0.0 if vs >= 0 else math.pi,
                          speed=abs(vs), vs=vs, vd=0.0, outline=box, points=box, footprint=box, dynamic=vs != 0.0,
                          prediction=np.c_[t, s + vs * t, np.full_like(t, d)] if vs != 0.0 else None)


def ego_on(path: Path, s: float, speed: float) -> EgoState:
    x, y = float(np.interp(s, path.s, path.x)), float(np.interp(s, path.s, path.y))
    return EgoState(x=x, y=y, yaw=float(np.interp(s, path.s, path.yaw)), speed=speed)


def d_at(path: Path, s: float) -> float:
    return float(np.interp(s, path.s, path.d))


# -- the decision ------------------------------------------------------------------------------------------
def test_nothing_moving_is_the_comfortable_stop():
    path = swerve()
    rest = minimal_risk_stop(path, ego_on(path, 5.0, 5.0), VEHICLE, CFG)
    assert rest.kind is RestKind.CLEAR and rest.near == ()
    assert rest.s == pytest.approx(5.0 + 5.0**2 / (2 * CFG.comfort_decel), abs=1e-6)
    assert rest.decel == pytest.approx(CFG.comfort_decel)


def test_an_oncoming_car_in_its_own_lane_leaves_the_comfortable_stop_as_it_is():
    path = swerve(at=200.0, back=210.0)  # no swerve ahead: the ego keeps its lane
    rest = minimal_risk_stop(path, ego_on(path, 5.0, 5.0), VEHICLE, CFG, [car("onc", 60.0, ONCOMING_D, -5.0)])
    assert rest.kind is RestKind.CLEAR


def test_in_the_band_mid_swerve_it_drives_on_back_into_its_lane_before_resting():
    path = swerve()
    onc = car("onc", 90.0, ONCOMING_D, -5.0)
    rest = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc])
    assert rest.kind is RestKind.LEAVE and rest.near == ("onc",)
    assert abs(d_at(path, rest.s) - ONCOMING_D) >= BAND  # at rest out of the band …
    assert rest.s < 50.0  # … at the first place it is (back in its lane at s ≈ 43)
    assert rest.decel <= CFG.comfort_decel + 1e-9  # and gently: that place lies past the comfortable stop


def test_the_rest_keeps_the_margin_for_a_noisy_prediction_off_the_band():
    # the oncoming car predicted 4 cm further out than it drives: at rest on the way back into the lane the car
    # must still be out of the band it really drives (paper_comparative, the optimizer dead from 6 s for 6 s)
    path = swerve()
    onc = car("onc", 90.0, ONCOMING_D + 0.04, -5.0)
    rest = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc])
    assert rest.kind is RestKind.LEAVE
    assert abs(d_at(path, rest.s) - ONCOMING_D) >= BAND + CFG.rest_lateral_margin - 0.04
    without = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG.model_copy(update={"rest_lateral_margin": 0.0}),
                                [onc])
    assert without.s < rest.s  # the margin is what moves the rest on


def test_before_the_swerve_it_stops_short_of_the_band_rather_than_cross_it():
    path = swerve()
    onc = car("onc", 90.0, ONCOMING_D, -5.0)
    # 6 m/s at s = 15: the comfortable stop (s = 24) lies in the band, the swerve enters it at s ≈ 22; max_decel
    # rests at s = 19.5
    rest = minimal_risk_stop(path, ego_on(path, 15.0, 6.0), VEHICLE, CFG, [onc])
    assert rest.kind is RestKind.SHORT
    assert abs(d_at(path, rest.s) - ONCOMING_D) >= BAND and 15.0 + 36 / 8 <= rest.s < 22.0
    assert CFG.comfort_decel < rest.decel <= VEHICLE.max_decel  # harder than comfort, as it must


def test_a_path_that_stays_in_the_band_is_a_stop_in_place():
    # the swerve never comes back within the path: out of the band only past the oncoming car, which it would meet
    # on the way
    path = swerve(back=500.0)
    rest = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [car("onc", 90.0, ONCOMING_D, -5.0)])
    assert rest.kind is RestKind.IN_PLACE and rest.decel == VEHICLE.max_decel


def test_a_parked_car_before_the_way_out_is_a_stop_in_place():
    path = swerve()
    parked = car("parked", 38.0, 2.8, 0.0)  # on the swerve, before it comes back: never driven into
    rest = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [car("onc", 90.0, ONCOMING_D, -5.0)],
                             static=[parked])
    assert rest.kind is RestKind.IN_PLACE


def test_the_path_own_stop_bounds_the_way_out():
    path = swerve()
    onc = car("onc", 90.0, ONCOMING_D, -5.0)
    assert minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc]).kind is RestKind.LEAVE
    blocked = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc], stop_s=38.0)
    assert blocked.kind is RestKind.IN_PLACE  # the corridor closes before the path leaves the band


def test_too_fast_to_stop_short_it_drives_through_and_out():
    path = swerve()
    onc = car("onc", 95.0, ONCOMING_D, -5.0)
    # 10 m/s at s = 19: even max_decel rests at s = 31.5, inside the band: out past it, at s ≈ 43
    rest = minimal_risk_stop(path, ego_on(path, 19.0, 10.0), VEHICLE, CFG, [onc])
    assert rest.kind is RestKind.LEAVE and abs(d_at(path, rest.s) - ONCOMING_D) >= BAND


def test_a_car_that_has_passed_by_now_is_no_reason_to_drive_on():
    path = swerve()
    onc = car("onc", 50.0, ONCOMING_D, -5.0)  # coming, 24 m ahead: the way out of the band would meet it
    assert minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc]).kind is RestKind.IN_PLACE
    # the same prediction 8 s on: the car is at s = 10, behind the ego and going away
    rest = minimal_risk_stop(path, ego_on(path, 26.0, 5.0), VEHICLE, CFG, [onc], elapsed=8.0)
    assert rest.kind is RestKind.CLEAR


def test_moved_on_counts_the_prediction_from_now():
    onc = car("onc", 50.0, ONCOMING_D, -5.0)
    later = moved_on(onc, 2.0)
    assert later.prediction[np.argmin(np.abs(later.prediction[:, 0]))][1] == pytest.approx(40.0)
    parked = car("p", 30.0, 0.0, 0.0)
    assert moved_on(parked, 2.0).s == 30.0


def test_a_follower_in_the_ego_lane_is_not_left_for():
    path = swerve(at=200.0, back=210.0)
    behind = car("behind", -4.0, 0.0, 6.0)  # coming up behind in the ego's own lane: braking only lets it closer
    assert minimal_risk_stop(path, ego_on(path, 5.0, 5.0), VEHICLE, CFG, [behind]).kind is RestKind.CLEAR


def test_the_rest_profile_never_speeds_up_and_rests_at_the_stop():
    path = swerve()
    ego = ego_on(path, 26.0, 5.0)
    rest = minimal_risk_stop(path, ego, VEHICLE, CFG, [car("onc", 90.0, ONCOMING_D, -5.0)])
    profile = rest_profile(path, ego, VEHICLE, CFG, rest)
    ahead = profile.s >= 26.0
    assert np.all(profile.v[ahead] <= 5.0 + 1e-9)
    assert profile.stop_s is not None and abs(profile.stop_s - rest.s) <= 1.0 + 1e-9
    assert np.all(profile.v[profile.s > rest.s + 1e-9] == 0.0)


# -- the cycle -------------------------------------------------------------------------------------------
def drive_stale(path: Path, s0: float, speed: float, dynamic=(), static=(), seconds: float = 12.0):
    """A car model at 50 Hz on `path` from s0 at `speed`; the path's last profile was planned at t = 0 and no
    path comes after: every tick from 0.25 s on is a stale one. Rows: t, x, y, speed, accel command, stop."""
    tc = TrackerCycle(0.25)
    tc.configure(VEHICLE, CFG)
    ego = ego_on(path, s0, speed)
    model = CarModel(VEHICLE, CarState(x=ego.x, y=ego.y, yaw=ego.yaw, speed=speed))
    tc.on_path(path, 0.0)
    tc.plan(PathStatus.OPTIMAL, None, ego, speed, dynamic, static)
    rows = []
    for i in range(int(seconds * 50)):
        st = model.state
        now = 0.02 * i
        ego = EgoState(x=st.x, y=st.y, yaw=st.yaw, speed=st.speed, steer=st.steer, accel=st.accel, stamp=now)
        cmd = tc.command(ego, now, 0.02)
        rows.append((now, st.x, st.y, st.speed, cmd.accel, cmd.stop, cmd.reason))
        model.step(cmd.accel, cmd.steer, 0.02)
    return tc, rows


def test_a_stale_path_mid_swerve_is_driven_out_of_the_oncoming_band_to_rest():
    path = swerve()
    tc, rows = drive_stale(path, 26.0, 5.0, dynamic=[car("onc", 90.0, ONCOMING_D, -5.0)])
    stale = [r for r in rows if r[0] > 0.3]
    assert all(r[5] and r[6] == StopReason.STALE_PATH for r in stale)  # a commanded stop all along
    assert max(r[4] for r in stale) <= 1e-9  # it never speeds up
    _t, _x, y, v = rows[-1][:4]
    assert v < 0.05 and abs(y - ONCOMING_D) >= BAND  # at rest, out of the band
    assert tc.rest is not None and tc.rest.kind is RestKind.LEAVE


def test_a_stale_path_with_nothing_coming_stops_as_before():
    path = swerve()
    tc, rows = drive_stale(path, 5.0, 5.0)
    assert tc.rest is not None and tc.rest.kind is RestKind.CLEAR
    _t, x, _y, v = rows[-1][:4]
    assert v < 0.05 and x < 5.0 + 5.0**2 / (2 * CFG.comfort_decel) + 1.5  # about the comfortable stop


def test_no_way_out_is_the_stop_in_place_of_old():
    path = swerve(back=500.0)
    tc, rows = drive_stale(path, 26.0, 5.0, dynamic=[car("onc", 90.0, ONCOMING_D, -5.0)])
    assert tc.rest is not None and tc.rest.kind is RestKind.IN_PLACE
    stale = [r for r in rows if 0.3 < r[0] < 1.0]
    assert all(r[4] == pytest.approx(-0.5 * VEHICLE.max_decel) for r in stale)
    assert rows[-1][3] < 0.05


def test_a_fresh_path_ends_the_stale_spell():
    path = swerve()
    tc, _ = drive_stale(path, 26.0, 5.0, dynamic=[car("onc", 90.0, ONCOMING_D, -5.0)], seconds=1.0)
    assert tc.rest is not None
    tc.on_path(path, 1.0)
    assert tc.rest is None and tc.rest_profile is None


def drive_fallback(path: Path, s0: float, speed: float, dynamic=(), seconds: float = 12.0):
    """As `drive_stale`, but the paths keep coming at 10 Hz labelled FALLBACK (a missed deadline each cycle: the
    last path sent again), each planned on: the tracker is never stale, only stopping. Rows: t, x, y, speed."""
    tc = TrackerCycle(0.25)
    tc.configure(VEHICLE, CFG)
    model = CarModel(VEHICLE, CarState(x=float(np.interp(s0, path.s, path.x)), y=float(np.interp(s0, path.s, path.y)),
                                       yaw=float(np.interp(s0, path.s, path.yaw)), speed=speed))
    rows = []
    for i in range(int(seconds * 50)):
        st = model.state
        now = 0.02 * i
        ego = EgoState(x=st.x, y=st.y, yaw=st.yaw, speed=st.speed, steer=st.steer, accel=st.accel, stamp=now)
        if i % 5 == 0:
            tc.on_path(path, now)
            tc.plan(PathStatus.FALLBACK if i else PathStatus.OPTIMAL, None, ego, 5.0,
                    [moved_on(o, now) for o in dynamic], ())
        cmd = tc.command(ego, now, 0.02)
        assert cmd.reason != StopReason.STALE_PATH
        rows.append((now, st.x, st.y, st.speed))
        model.step(cmd.accel, cmd.steer, 0.02)
    return rows


def test_fallback_paths_mid_swerve_are_braked_on_to_a_rest_out_of_the_oncoming_band():
    path = swerve()
    onc = car("onc", 90.0, ONCOMING_D, -5.0)
    # the comfortable stop from s = 26 at 5 m/s (s ≈ 32) lies in the band: the rest is the minimal-risk stop's
    assert abs(d_at(path, 26.0 + 5.0**2 / (2 * CFG.comfort_decel)) - ONCOMING_D) < BAND
    _t, _x, y, v = drive_fallback(path, 26.0, 5.0, dynamic=[onc])[-1]
    assert v < 0.05 and abs(y - ONCOMING_D) >= BAND


def test_fallback_paths_with_nothing_coming_rest_at_the_comfortable_stop():
    _t, x, _y, v = drive_fallback(swerve(), 26.0, 5.0)[-1]
    # about the comfortable stop (planned anew each cycle from a speed the jerk-limited braking lowers late) — far
    # short of the way out of the band (s = 44) it has no reason to drive to
    comfortable = 26.0 + 5.0**2 / (2 * CFG.comfort_decel)
    assert v < 0.05 and comfortable - 0.5 < x < comfortable + CFG.stop_margin
