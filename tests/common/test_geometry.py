"""Planar geometry: overlap and distance against shapely's (GEOS), and the batched ones against the per-pair ones."""

import numpy as np
import pytest
import shapely  # a test dependency (pyproject's `test` extra): the reference overlap and distance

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


# -- the referee's referee: shapely (GEOS, exact predicates) on ≥ 3,000 pairs --------------------------------
# The ground truth of every pair is shapely's convex hull of the vertex set (a Polygon, or a LineString / Point for
# a degenerate one), so orientation and repeated or collinear vertices do not matter to it.
SHAPELY_PAIRS = {"random": 1500, "clockwise": 500, "nearly_parallel": 500, "near_contact": 500, "touching": 300,
                 "degenerate": 300}


def _turned(rng: np.random.Generator, pts: np.ndarray) -> np.ndarray:
    return pts[::-1] if rng.random() < 0.5 else pts


def _pair(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two convex vertex lists of the kind named (see SHAPELY_PAIRS)."""
    if kind == "random":  # 3-12 vertices each, about half of the pairs overlapping
        return random_convex(rng, int(rng.integers(3, 13))), random_convex(rng, int(rng.integers(3, 13)))
    if kind == "clockwise":  # one or both listed clockwise, as a careless caller (or a mirrored frame) gives them
        a, b = random_convex(rng, int(rng.integers(3, 9))), random_convex(rng, int(rng.integers(3, 9)))
        return (a[::-1], _turned(rng, b)) if rng.random() < 0.5 else (_turned(rng, a), b[::-1])
    if kind == "nearly_parallel":  # two cars side by side, headings 1e-7..1e-3 rad apart, gap ±(1e-6..1e-2) m
        yaw = rng.uniform(-np.pi, np.pi)
        tilt = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-7.0, -3.0)
        gap = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-6.0, -2.0)
        a = box_corners(0.0, 0.0, yaw, 4.5, 1.8)
        # b's near side at a's far side + gap along a's left normal, its centre shifted along the heading too
        along, normal = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
        centre = rng.uniform(-4.0, 4.0) * along + (1.8 + gap) * normal
        b = box_corners(centre[0], centre[1], yaw + tilt, 4.5, 1.8)
        return _turned(rng, a), _turned(rng, b)
    if kind == "near_contact":  # b's vertex 1e-7..1e-3 m from a's outermost vertex along u: outside, or inside a
        a, b = random_convex(rng, int(rng.integers(3, 9))), random_convex(rng, int(rng.integers(3, 9)))
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        tip, depth = a[np.argmax(a @ u)], 10.0 ** rng.uniform(-7.0, -3.0)
        inward = (a.mean(axis=0) - tip) / np.linalg.norm(a.mean(axis=0) - tip)
        to = tip + depth * (u if rng.random() < 0.5 else inward)  # beyond a's support line, or into a
        return a, b + (to - b[np.argmin(b @ u)])
    if kind == "touching":  # exactly touching where the arithmetic is exact: axis-aligned edges, dyadic coordinates
        w, h = rng.integers(1, 9, 2) * 0.25
        a = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
        bw, bh = rng.integers(1, 9, 2) * 0.25
        how = rng.integers(0, 3)
        if how == 0:  # side to side, sharing a part of the edge (or only a corner at either end)
            x0, y0 = w, rng.integers(-round(bh / 0.25), round(h / 0.25) + 1) * 0.25
        elif how == 1:  # corner to corner
            x0, y0 = w, h
        else:  # a triangle's vertex on a's top edge
            x0, y0 = rng.integers(0, round(w / 0.25) + 1) * 0.25, h
            tri = np.array([[x0, y0], [x0 + bw, y0 + bh], [x0 - bw, y0 + bh]])
            return _turned(rng, a), _turned(rng, tri)
        b = np.array([[x0, y0], [x0 + bw, y0], [x0 + bw, y0 + bh], [x0, y0 + bh]])
        quarter = rng.integers(0, 4)  # the same picture turned by a multiple of 90° (exact)
        rot = np.linalg.matrix_power(np.array([[0.0, -1.0], [1.0, 0.0]]), int(quarter))
        return _turned(rng, a @ rot.T), _turned(rng, b @ rot.T)
    # degenerate: a repeated vertex, collinear vertices, a zero-width box (a segment) or all vertices at one point,
    # against a proper polygon or another degenerate one
    def degenerate() -> np.ndarray:
        p = random_convex(rng, int(rng.integers(3, 8)))
        how = rng.integers(0, 4)
        if how == 0:  # a vertex twice in a row (a closed outline's last point): a zero-length edge
            i = int(rng.integers(0, len(p)))
            return np.insert(p, i, p[i], axis=0)
        if how == 1:  # the midpoint of an edge inserted: three collinear vertices
            i = int(rng.integers(0, len(p)))
            return np.insert(p, i + 1, 0.5 * (p[i] + p[(i + 1) % len(p)]), axis=0)
        if how == 2:
            return box_corners(*rng.uniform(-3.0, 3.0, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 4.0), 0.0)
        return np.repeat(rng.uniform(-2.0, 2.0, (1, 2)), int(rng.integers(1, 5)), axis=0)

    other = degenerate() if rng.random() < 0.3 else random_convex(rng, int(rng.integers(3, 8)))
    return (degenerate(), other) if rng.random() < 0.5 else (other, degenerate())


def hull(pts: np.ndarray) -> shapely.Geometry:
    return shapely.MultiPoint(pts).convex_hull


def test_overlap_and_distance_agree_with_shapely_on_3000_pairs_touching_parallel_clockwise_degenerate():
    rng = np.random.default_rng(38)
    pairs = [(kind, *_pair(kind, rng)) for kind, n in SHAPELY_PAIRS.items() for _ in range(n)]
    assert len(pairs) >= 3000
    truth = np.array([hull(a).intersects(hull(b)) for _, a, b in pairs])
    want_dist = np.array([hull(a).distance(hull(b)) for _, a, b in pairs])
    wrong = [(kind, a.tolist(), b.tolist()) for (kind, a, b), t in zip(pairs, truth) if convex_overlap(a, b) != t]
    assert not wrong, f"{len(wrong)} overlap verdicts differ from shapely's, e.g. {wrong[:2]}"
    dist = np.array([convex_distance(a, b) for _, a, b in pairs])
    far = np.flatnonzero(np.abs(dist - want_dist) > 1e-9)
    assert far.size == 0, [(pairs[i][0], dist[i], want_dist[i]) for i in far[:5]]
    # the batched ones, one batch per pair of outline sizes
    by_size: dict[tuple[int, int], list[int]] = {}
    for i, (_, a, b) in enumerate(pairs):
        by_size.setdefault((len(a), len(b)), []).append(i)
    for rows in by_size.values():
        a, b = np.array([pairs[i][1] for i in rows]), np.array([pairs[i][2] for i in rows])
        np.testing.assert_array_equal(convex_overlaps(a, b), truth[rows])
        np.testing.assert_allclose(convex_distances(a, b), want_dist[rows], rtol=0.0, atol=1e-9)
    for kind in SHAPELY_PAIRS:  # every kind has both verdicts, and touching pairs really touch
        seen = truth[[i for i, p in enumerate(pairs) if p[0] == kind]]
        assert 0.05 < seen.mean() <= (1.0 if kind == "touching" else 0.95), (kind, seen.mean())
    touching = [i for i, p in enumerate(pairs) if p[0] == "touching"]
    assert np.all(want_dist[touching] == 0.0) and np.all(truth[touching])
