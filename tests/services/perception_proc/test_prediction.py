"""The dynamic obstacles' predictions out of a DP cycle (`services/perception_proc/prediction.py`): at constant
velocity, along a recorded future, a lane-following vehicle's lateral travel."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.model import FrenetObstacle
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.core import process

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene_helpers import CFG, DEFAULTS, EGO, ROAD, STRAIGHT, by_id, obj, ped, run


def test_oncoming_car_predicted_d_on_the_knots_it_reaches():
    car = obj("oncoming", 80.0, 3.5, heading=math.pi, speed=7.0)
    (o,) = run([car]).dynamic
    np.testing.assert_allclose(o.prediction[:, 0], np.arange(61) * 0.1, atol=1e-12)
    np.testing.assert_allclose(o.prediction[:, 1], 80.0 - 7.0 * o.prediction[:, 0], atol=1e-9)
    np.testing.assert_allclose(o.prediction[:, 2], 3.5, atol=1e-9)
    knots = np.arange(100.0)
    # its front (80 − 2.25 at t = 0) sweeps down to 80 − 7·6 − 2.25 = 35.75 within the horizon
    reached = (knots >= 35.75) & (knots <= 82.25)
    assert o.predicted_d.shape == (100,)
    np.testing.assert_allclose(o.predicted_d[reached], 3.5, atol=1e-9)
    assert np.all(np.isnan(o.predicted_d[~reached]))


def test_crossing_pedestrian_predicted_d_is_where_it_stands_on_its_knots():
    walker = ped("w", 30.0, -3.0, heading=math.pi / 2, speed=1.0)
    (o,) = run([walker]).dynamic
    knots = np.arange(100.0)
    here = np.abs(knots - 30.0) <= 0.25 + 1e-9
    np.testing.assert_allclose(o.predicted_d[here], -3.0, atol=1e-9)  # covered at t = 0
    assert np.all(np.isnan(o.predicted_d[~here]))
    np.testing.assert_allclose(o.prediction[-1, 1:], [30.0, 3.0], atol=1e-9)


def test_a_recorded_future_is_the_prediction_and_its_knots_instead_of_constant_velocity():
    # a car at 10 m/s in the left lane that changes into the ego's lane over its first 2 s, then stands at 40 m:
    # constant velocity would keep it in its lane
    future = np.array([[0.0, 20.0, 3.5], [2.0, 40.0, 0.0], [10.0, 40.0, 0.0]])
    car = obj("cut-in", 20.0, 3.5, speed=10.0)
    cv = by_id(run([car]))["cut-in"]
    both = by_id(run([dataclasses.replace(car, future=future), obj("other", 60.0, -2.0, speed=3.0)]))
    o, other = both["cut-in"], both["other"]
    np.testing.assert_allclose(o.prediction[:, 0], np.arange(61) * 0.1, atol=1e-12)  # the horizon, 6 s
    t = o.prediction[:, 0]
    np.testing.assert_allclose(o.prediction[:, 1], np.interp(t, future[:, 0], future[:, 1]), atol=1e-9)
    np.testing.assert_allclose(o.prediction[:, 2], np.interp(t, future[:, 0], future[:, 2]), atol=1e-9)
    # d̂ at each knot: the d when its extent (behind 2.25 + 3 m, ahead 2.25 + 3 m) first covers the knot
    behind, ahead = o.s - o.footprint[:, 0].min(), o.footprint[:, 0].max() - o.s
    knots = run([car]).grid.s
    covered = (knots[None, :] >= o.prediction[:, 1:2] - behind) & (knots[None, :] <= o.prediction[:, 1:2] + ahead)
    expected = np.where(covered.any(axis=0), o.prediction[np.argmax(covered, axis=0), 2], np.nan)
    np.testing.assert_allclose(o.predicted_d, expected, atol=1e-12)
    assert np.nanmin(o.predicted_d) == pytest.approx(0.0) and np.nanmin(cv.predicted_d) == pytest.approx(3.5)
    # the other object, without a future, keeps its constant-velocity prediction
    np.testing.assert_array_equal(other.prediction, by_id(run([obj("other", 60.0, -2.0, speed=3.0)]))["other"].prediction)


def test_a_recorded_future_shorter_than_the_horizon_ends_the_prediction_there():
    future = np.array([[0.0, 30.0, 0.0], [1.5, 45.0, 0.0]])  # the obstacle leaves the scene after 1.5 s
    (o,) = run([dataclasses.replace(obj("x", 30.0, 0.0, speed=10.0), future=future)]).dynamic
    np.testing.assert_allclose(o.prediction[:, 0], np.arange(16) * 0.1, atol=1e-12)
    assert o.prediction[-1, 1] == pytest.approx(45.0)


def _brute_predicted_d(o: FrenetObstacle, knots: np.ndarray, tol: float) -> np.ndarray:
    behind, ahead = o.s - o.footprint[:, 0].min(), o.footprint[:, 0].max() - o.s
    t_s = o.prediction[:, 1][:, None]
    covered = (knots[None, :] >= t_s - behind - tol) & (knots[None, :] <= t_s + ahead + tol)
    first = np.argmax(covered, axis=0)
    return np.where(covered.any(axis=0), o.prediction[first, 2], np.nan)


@settings(max_examples=80, deadline=None)
@given(
    s=st.floats(-20.0, 140.0),
    d=st.floats(-4.0, 6.0),
    heading=st.floats(-math.pi, math.pi),
    speed=st.floats(0.5, 25.0),
    length=st.floats(0.3, 12.0),
    dt=st.sampled_from([0.05, 0.1, 0.25]),
)
def test_predicted_d_matches_a_search_over_the_prediction(s, d, heading, speed, length, dt):
    cfg = PerceptionConfig(longitudinal_buffer=3.0, prediction_dt=dt)
    scene = run([obj("x", s, d, heading=heading, speed=speed, length=length, width=1.0)], config=cfg)
    if not scene.dynamic:
        return  # out of range
    (o,) = scene.dynamic
    knots = scene.grid.s
    loose, tight = _brute_predicted_d(o, knots, 1e-7), _brute_predicted_d(o, knots, -1e-7)
    clear = (np.isnan(loose) == np.isnan(tight)) & np.isclose(loose, tight, equal_nan=True)
    np.testing.assert_allclose(o.predicted_d[clear], loose[clear], atol=1e-8)  # d grows by ḋ·dt per sample: one sample of rounding in t


def test_a_vehicle_along_the_lane_keeps_its_d_in_the_prediction_despite_heading_noise():
    # 0.05 rad off the lane at 7 m/s would drift 3.5 m over 10 s; it is read as noise
    noisy = obj("oncoming", 60.0, 3.5, heading=math.pi - 0.05, speed=7.0)
    (o,) = run([noisy], config=CFG.model_copy(update={"prediction_horizon": 10.0})).dynamic
    assert o.vd == 0.0
    np.testing.assert_allclose(o.prediction[:, 2], 3.5, atol=1e-9)
    turning = obj("turning", 60.0, 1.0, heading=0.6, speed=7.0)
    (t,) = run([turning], config=CFG).dynamic
    assert t.vd == pytest.approx(7.0 * math.sin(0.6), rel=1e-6)


def test_a_lane_following_vehicle_moves_sideways_at_its_measured_rate_by_at_most_one_lane_change():
    car = obj("car", 40.0, 3.5, heading=0.03, speed=20.0)  # a lane change's heading, within the tolerance
    cfg = DEFAULTS.model_copy(update={"prediction_horizon": 6.0})
    # no measured rate: one frame's heading is not trusted, the car keeps its d
    still = by_id(process([car], EGO, STRAIGHT, ROAD, cfg))["car"]
    assert still.vd == 0.0 and np.allclose(still.prediction[:, 2], 3.5)
    # a measured −1 m/s: it moves over, and stops after lane_change_width
    moving = by_id(process([car], EGO, STRAIGHT, ROAD, cfg, lateral_rates={"car": -1.0}))["car"]
    assert moving.vd == -1.0
    d = moving.prediction[:, 2]
    assert d[10] == pytest.approx(2.5) and d[-1] == pytest.approx(3.5 - cfg.lane_change_width)
    # below lateral_speed_threshold the rate is taken as noise
    slow = by_id(process([car], EGO, STRAIGHT, ROAD, cfg, lateral_rates={"car": -0.3}))["car"]
    assert slow.vd == 0.0
    # a crossing car (heading beyond the tolerance) moves at v·sin θ, without the bound
    crosser = obj("crosser", 40.0, 8.0, heading=-math.pi / 2, speed=2.0)
    across = by_id(process([crosser], EGO, STRAIGHT, ROAD, cfg, lateral_rates={"crosser": -9.0}))["crosser"]
    assert across.vd == pytest.approx(-2.0) and across.prediction[-1, 2] == pytest.approx(8.0 - 12.0)
