"""Planar geometry of convex footprints (boxes, hulls): corners, overlap, distance."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def box_corners(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, length: float, width: float) -> Array:
    """Corners of a length × width box centred at (x, y) with heading yaw, counter-clockwise; (4, 2) [m].

    Arrays of centres and headings (shape S) give S + (4, 2): one box per entry.
    """
    x, y, yaw = (np.asarray(v, dtype=float)[..., None] for v in (x, y, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = 0.5 * length, 0.5 * width
    lx, ly = np.array([hl, -hl, -hl, hl]), np.array([hw, hw, -hw, -hw])
    return np.stack([lx * c - ly * s + x, lx * s + ly * c + y], axis=-1)


def _axes(poly: Array) -> Array:
    """Edge normals (k, 2) of a polygon, zero-length edges left out; not normalised (see convex_overlap)."""
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.c_[-edges[:, 1], edges[:, 0]]
    return normals[np.abs(normals).max(axis=1) > 1e-12]


def convex_overlap(a: Array, b: Array) -> bool:
    """True when two convex polygons (vertices in order, either way round) intersect or touch (separating-axis
    test).

    The axes: every edge normal of both, and the direction between their vertex means. Edge normals alone decide
    for any pair with one polygon of non-zero area; the extra axis decides when both have none (two points, a
    point and a segment, two collinear segments), where the two sets' difference is a point or a segment along
    that direction. The axes are not normalised: comparing projections needs no unit length, and without the
    division vertices on a binary grid project exactly, so polygons touching there are found touching.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    between = (a.mean(axis=0) - b.mean(axis=0))[None]
    for axis in np.vstack([_axes(a), _axes(b), between[np.abs(between).max(axis=1) > 1e-12]]):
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


# -- batches: one pair of polygons per row, for the per-sample checks of a whole run -----------
def _batch_axes(poly: Array) -> tuple[Array, Array]:
    """Edge normals (n, P, 2) of polygons (n, P, 2), not normalised, and which edges are long enough to have one."""
    edges = np.roll(poly, -1, axis=1) - poly
    normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
    return normals, np.abs(normals).max(axis=-1) > 1e-12


def convex_overlaps(a: Array, b: Array) -> NDArray[np.bool_]:
    """`convex_overlap` row by row: a (n, P, 2) against b (n, Q, 2) → (n,)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    na, va = _batch_axes(a)
    nb, vb = _batch_axes(b)
    between = (a.mean(axis=1) - b.mean(axis=1))[:, None]  # (n, 1, 2): the extra axis of convex_overlap
    vc = np.abs(between).max(axis=-1) > 1e-12
    axes, valid = np.concatenate([na, nb, between], axis=1), np.concatenate([va, vb, vc], axis=1)
    pa = np.einsum("npk,nak->npa", a, axes)
    pb = np.einsum("nqk,nak->nqa", b, axes)
    separated = (pa.max(axis=1) < pb.min(axis=1)) | (pb.max(axis=1) < pa.min(axis=1))
    return ~np.any(separated & valid, axis=1)


def _vertex_edge_distance(points: Array, poly: Array) -> Array:
    """Smallest distance (n,) from the points (n, Q, 2) to the edges of poly (n, P, 2)."""
    a = poly
    ab = np.roll(poly, -1, axis=1) - poly
    rel = points[:, None, :, :] - a[:, :, None, :]  # (n, P, Q, 2)
    den = np.maximum(np.einsum("npk,npk->np", ab, ab), 1e-18)
    t = np.clip(np.einsum("npqk,npk->npq", rel, ab) / den[:, :, None], 0.0, 1.0)
    gap = rel - t[..., None] * ab[:, :, None, :]
    return np.sqrt(np.einsum("npqk,npqk->npq", gap, gap)).min(axis=(1, 2))


def convex_distances(a: Array, b: Array) -> Array:
    """`convex_distance` row by row: a (n, P, 2) against b (n, Q, 2) → (n,) [m], 0 where they overlap."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape[0] == 0:
        return np.zeros(0)
    best = np.minimum(_vertex_edge_distance(b, a), _vertex_edge_distance(a, b))
    return np.where(convex_overlaps(a, b), 0.0, best)
