"""Frenet frame: round trips, foot points on curves, extensions, heading changes."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.frenet import ReferencePath, wrap_angle
from common.scenario import load_scenario

SCENARIOS = sorted((Path(__file__).parents[2] / "scenarios").glob("*.json"))


@pytest.fixture(scope="module", params=SCENARIOS, ids=lambda p: p.stem)
def ref(request) -> ReferencePath:
    return ReferencePath(load_scenario(request.param).reference_path.waypoints)


def test_round_trip_within_1e6_for_d_up_to_5m(ref):
    rng = np.random.default_rng(1)
    s = rng.uniform(0.0, ref.length, 4000)
    d = rng.uniform(-5.0, 5.0, 4000)
    s2, d2 = ref.to_frenet(ref.to_cartesian(s, d))
    assert np.max(np.abs(s2 - s)) <= 1e-6
    assert np.max(np.abs(d2 - d)) <= 1e-6


def test_round_trip_beyond_the_ends(ref):
    s = np.array([-7.0, -0.5, ref.length + 0.5, ref.length + 30.0])
    d = np.array([1.0, -2.0, 0.3, -4.0])
    s2, d2 = ref.to_frenet(ref.to_cartesian(s, d))
    np.testing.assert_allclose(s2, s, atol=1e-9)
    np.testing.assert_allclose(d2, d, atol=1e-9)


def test_s_is_arc_length(ref):
    s = np.linspace(0.0, ref.length, 20001)
    xy = ref.point(s)
    arc = np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))
    assert arc == pytest.approx(ref.length, rel=1e-6)


def test_circle_foot_point_is_on_the_curve_not_the_nearest_waypoint():
    # Quarter circle of radius 20 with sparse waypoints: the nearest waypoint is far from the foot point.
    ang = np.linspace(0.0, np.pi / 2, 7)
    ref = ReferencePath(np.c_[20 * np.sin(ang), 20 - 20 * np.cos(ang)])
    phi = np.pi / 2 * 0.37  # between waypoints
    for d in (-3.0, 0.0, 2.5):
        r = 20.0 - d  # left of a left turn is towards the centre
        p = np.array([r * np.sin(phi), 20 - r * np.cos(phi)])
        s, dd = ref.to_frenet(p)
        assert float(dd) == pytest.approx(d, abs=2e-3)
        assert float(s) == pytest.approx(20 * phi, rel=2e-3)
    kappa = ref.curvature(np.linspace(3, ref.length - 3, 50))
    np.testing.assert_allclose(kappa, 1 / 20, rtol=2e-2)


def test_heading_curvature_and_heading_changes_on_a_straight_line():
    ref = ReferencePath([[0, 0], [10, 10], [20, 20]])
    s = np.linspace(0, 40, 41)
    np.testing.assert_allclose(ref.heading(s), np.pi / 4, atol=1e-9)
    np.testing.assert_allclose(ref.curvature(s), 0.0, atol=1e-9)
    dpsi = ref.heading_changes(s)
    assert dpsi.shape == (40,)
    np.testing.assert_allclose(dpsi, 0.0, atol=1e-9)


def test_heading_changes_sum_to_the_turn():
    sc = load_scenario(next(p for p in SCENARIOS if p.stem == "curved_road"))
    ref = ReferencePath(sc.reference_path.waypoints)
    s = np.arange(0.0, ref.length + 1e-9, 1.0)
    assert np.sum(ref.heading_changes(s)) == pytest.approx(np.pi / 2, abs=1e-3)


def test_duplicate_waypoints_are_ignored_and_degenerate_paths_rejected():
    ref = ReferencePath([[0, 0], [0, 0], [5, 0], [10, 0]])
    assert ref.length == pytest.approx(10.0)
    with pytest.raises(ValueError):
        ReferencePath([[1, 1], [1, 1]])
    with pytest.raises(ValueError):
        ReferencePath([[1, 1, 1]])


@settings(max_examples=60, deadline=None)
@given(st.floats(-np.pi * 3, np.pi * 3), st.floats(-np.pi, np.pi))
def test_map_yaw_and_frenet_heading_are_inverse(yaw, s_frac):
    ref = ReferencePath([[0, 0], [30, 0], [45, 15], [45, 40]])
    s = (s_frac + np.pi) / (2 * np.pi) * ref.length
    h = ref.frenet_heading(yaw, s)
    assert -np.pi <= h < np.pi
    assert float(wrap_angle(ref.map_yaw(h, s) - yaw)) == pytest.approx(0.0, abs=1e-9)
