"""The convex hull of a cluster's points (`services/perception_proc/outlines.py`) against Qhull's, degenerate sets
included."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, QhullError

from services.perception_proc.outlines import convex_hull

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene_helpers import inside_convex


def _area(polygon: np.ndarray) -> float:
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@settings(max_examples=150, deadline=None)
@given(pts=st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=3, max_size=80))
def test_convex_hull_contains_all_points_and_matches_qhull_area(pts):
    p = np.asarray(pts, dtype=float)
    hull = convex_hull(p)
    assert {tuple(v) for v in hull} <= {tuple(v) for v in p}
    if len(hull) < 3:
        assert len({tuple(v) for v in p}) <= 2 or np.linalg.matrix_rank(p - p[0], tol=1e-9) <= 1
        return
    assert np.all(inside_convex(hull, p, tol=1e-9))
    try:
        want = ConvexHull(p).volume
    except QhullError:  # too thin for Qhull
        want = 0.0
    assert _area(hull) == pytest.approx(want, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("n", [5, 20, 32, 33, 200])
def test_convex_hull_vertices_equal_qhull_on_random_sets(n):
    p = np.random.default_rng(n).normal(size=(n, 2))
    assert {tuple(v) for v in convex_hull(p)} == {tuple(v) for v in p[ConvexHull(p).vertices]}
    assert _area(convex_hull(p)) > 0


@pytest.mark.parametrize(
    ("points", "want"),
    [
        ([[1.0, 1.0]], [[1.0, 1.0]]),
        ([[1.0, 1.0]] * 5, [[1.0, 1.0]]),
        ([[0.0, 0.0], [2.0, 2.0], [1.0, 1.0], [3.0, 3.0]], [[0.0, 0.0], [3.0, 3.0]]),
        ([[float(i), 0.0] for i in range(40)], [[0.0, 0.0], [39.0, 0.0]]),  # past the chain size: Qhull fails
        ([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.0]], [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
    ],
    ids=["one", "coincident", "collinear", "collinear_many", "duplicates_and_edge_point"],
)
def test_convex_hull_degenerate_sets(points, want):
    np.testing.assert_allclose(convex_hull(np.asarray(points)), want)
