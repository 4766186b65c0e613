"""Planar geometry: the batched overlap and distance against the per-pair ones they replace."""

import numpy as np
import pytest

from common.geometry import box_corners, convex_distance, convex_distances, convex_overlap, convex_overlaps


def random_convex(rng: np.random.Generator, n: int) -> np.ndarray:
    """A convex polygon: n points on an ellipse at sorted angles, rotated and moved (counter-clockwise)."""
    angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    a, b = rng.uniform(0.2, 3.0, 2)
    pts = np.c_[a * np.cos(angles), b * np.sin(angles)]
    yaw = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    return pts @ rot + rng.uniform(-4.0, 4.0, 2)


@pytest.mark.parametrize("sizes", [(4, 4), (4, 7), (3, 12)])
def test_batched_overlap_and_distance_equal_the_per_pair_ones_on_random_polygons(sizes):
    rng = np.random.default_rng(sum(sizes))
    a = np.array([random_convex(rng, sizes[0]) for _ in range(400)])
    b = np.array([random_convex(rng, sizes[1]) for _ in range(400)])
    overlap = convex_overlaps(a, b)
    dist = convex_distances(a, b)
    expected_overlap = np.array([convex_overlap(p, q) for p, q in zip(a, b)])
    expected_dist = np.array([convex_distance(p, q) for p, q in zip(a, b)])
    np.testing.assert_array_equal(overlap, expected_overlap)
    np.testing.assert_allclose(dist, expected_dist, rtol=0.0, atol=1e-9)
    assert 0.1 < overlap.mean() < 0.9  # both cases are exercised


def test_batched_checks_handle_a_repeated_vertex_and_an_empty_batch():
    box = box_corners(0.0, 0.0, 0.3, 4.0, 2.0)
    closed = np.r_[box, box[:1]]  # a closed outline repeats its first vertex: a zero-length edge
    far = np.r_[box, box[:1]] + (10.0, 0.0)
    np.testing.assert_array_equal(convex_overlaps(closed[None], closed[None] + 0.5), [True])
    np.testing.assert_allclose(convex_distances(closed[None], far[None]), [convex_distance(closed, far)], atol=1e-12)
    assert convex_distances(np.zeros((0, 4, 2)), np.zeros((0, 4, 2))).shape == (0,)


def test_box_corners_of_arrays_are_the_boxes_one_by_one():
    x, y, yaw = np.array([0.0, 1.5, -2.0]), np.array([0.0, -1.0, 3.0]), np.array([0.0, 0.7, -2.9])
    many = box_corners(x, y, yaw, 4.5, 1.8)
    assert many.shape == (3, 4, 2)
    for i in range(3):
        np.testing.assert_allclose(many[i], box_corners(x[i], y[i], yaw[i], 4.5, 1.8), atol=1e-15)
    np.testing.assert_allclose(box_corners(1.0, 2.0, 0.0, 4.0, 2.0), [[3, 3], [-1, 3], [-1, 1], [3, 1]], atol=1e-15)
