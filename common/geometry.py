"""Planar geometry of convex footprints (boxes, hulls): corners, overlap, distance."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def box_corners(x: float, y: float, yaw: float, length: float, width: float) -> Array:
    """Corners of a length × width box centred at (x, y) with heading yaw, counter-clockwise; (4, 2) [m]."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def _axes(poly: Array) -> Array:
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.c_[-edges[:, 1], edges[:, 0]]
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals[norm[:, 0] > 1e-12] / norm[norm[:, 0] > 1e-12]


def convex_overlap(a: Array, b: Array) -> bool:
    """True when two convex polygons (vertices in order) intersect (separating-axis test)."""
    for axis in np.vstack([_axes(a), _axes(b)]):
        pa, pb = a @ axis, b @ axis
        if pa.max() < pb.min() or pb.max() < pa.min():
            return False
    return True


def _point_segment_distance(p: Array, a: Array, b: Array) -> Array:
    """Distances from points p (n, 2) to segment a→b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def convex_distance(a: Array, b: Array) -> float:
    """Euclidean distance between two convex polygons, 0 when they overlap [m]."""
    if convex_overlap(a, b):
        return 0.0
    best = np.inf
    for poly, other in ((a, b), (b, a)):
        nxt = np.roll(poly, -1, axis=0)
        for p0, p1 in zip(poly, nxt):
            best = min(best, float(_point_segment_distance(other, p0, p1).min()))
    return best
