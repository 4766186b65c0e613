"""DBSCAN's labels of the static pedestrians' centres (`services/perception_proc/clustering.py`) against sklearn's."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from services.perception_proc.clustering import dbscan_labels


@settings(max_examples=150, deadline=None)
@given(
    pts=st.lists(st.tuples(st.integers(0, 20), st.integers(0, 8)), min_size=1, max_size=40),
    scale=st.sampled_from([0.25, 0.5, 0.7]),
    eps=st.sampled_from([0.5, 1.0, 1.5, 2.0]),
    min_samples=st.integers(1, 5),
)
def test_dbscan_labels_equal_sklearn(pts, scale, eps, min_samples):
    x = np.asarray(pts, dtype=float) * scale  # lattice: duplicates and exact-ε neighbours
    want = DBSCAN(eps=eps, min_samples=min_samples, algorithm="kd_tree").fit(x).labels_
    np.testing.assert_array_equal(dbscan_labels(x, eps, min_samples), want)


@pytest.mark.parametrize(
    "order", [[0, 1, 2, 3, 4, 5, 6, 7, 8], [8, 4, 5, 6, 7, 0, 1, 2, 3], [4, 0, 8, 1, 5, 2, 6, 3, 7]]
)
def test_dbscan_border_point_joins_the_first_cluster_that_reaches_it(order):
    """ε = 1, 4 samples: X = (0.9, 0) reaches one core of each cluster but is no core itself."""
    a = [[0.0, 0.0], [-0.5, 0.0], [-0.5, 0.3], [-0.5, -0.3]]
    b = [[1.8, 0.0], [2.3, 0.0], [2.3, 0.3], [2.3, -0.3]]
    x = np.array(a + b + [[0.9, 0.0]])[order]
    labels = dbscan_labels(x, 1.0, 4)
    np.testing.assert_array_equal(labels, DBSCAN(eps=1.0, min_samples=4).fit(x).labels_)
    border = order.index(8)
    assert labels[border] == 0 and set(labels) == {0, 1}


def test_dbscan_labels_equal_sklearn_on_many_points():
    x = np.random.default_rng(3).uniform(0.0, 40.0, (400, 2))  # past the dense-closure size
    want = DBSCAN(eps=1.5, min_samples=3).fit(x).labels_
    np.testing.assert_array_equal(dbscan_labels(x, 1.5, 3), want)
