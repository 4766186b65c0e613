"""Outlines as polygons stacked in one array (polygon p the rows offsets[p]:offsets[p+1]): the points along their
edges, the rows of chosen polygons, and the convex hull of a cluster's points. Pure."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from common.model import Array

# Below this many points a monotone chain in Python beats a Qhull call.
_CHAIN_MAX = 32
_EMPTY_POINTS = np.empty((0, 2))
_EMPTY_INDEX = np.empty(0, dtype=np.intp)


def convex_hull(points: Array) -> Array:
    """Counter-clockwise convex hull vertices of (n ≥ 1, 2) points, collinear ones dropped.

    Collinear or coincident points give the segment between the two extreme points, or the
    single point. Qhull for large sets; below `_CHAIN_MAX` points a monotone chain is faster
    than Qhull's call overhead (≈ 20 µs, two hulls per pedestrian cluster).
    """
    if len(points) > _CHAIN_MAX:
        try:
            return points[ConvexHull(points).vertices]
        except QhullError:  # no area: the chain handles the degenerate cases
            pass
    return _monotone_chain(points)



def densify(
    vertices: Array, offsets: NDArray[np.intp], spacing: float
) -> tuple[Array, NDArray[np.intp], NDArray[np.intp]]:
    """Points every ≤ `spacing` along the edges of closed polygons, vertices included.

    `vertices` are the polygons' vertices stacked, polygon p being rows offsets[p]:offsets[p+1].
    Returns the points stacked the same way, their offsets, and each input vertex's row in them.
    """
    m = len(vertices)
    if m == 0:
        return _EMPTY_POINTS, np.zeros_like(offsets), _EMPTY_INDEX
    following = np.arange(1, m + 1)
    following[offsets[1:] - 1] = offsets[:-1]  # the last vertex closes onto the first
    edge = vertices[following] - vertices
    pieces = np.maximum(1, np.ceil(np.hypot(edge[:, 0], edge[:, 1]) / spacing - 1e-9)).astype(np.intp)
    start = np.r_[0, np.cumsum(pieces)]
    e = np.repeat(np.arange(m), pieces)
    frac = (np.arange(start[-1]) - start[e]) / pieces[e]
    return vertices[e] + frac[:, None] * edge[e], start[offsets], start[:-1]


def stacked_rows(offsets: NDArray[np.intp], owners: NDArray[np.intp]) -> NDArray[np.intp]:
    """Row indices offsets[i]:offsets[i+1] of the owners i, concatenated."""
    start, count = offsets[owners], offsets[owners + 1] - offsets[owners]
    return np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())


def _monotone_chain(points: Array) -> Array:
    """Andrew's monotone chain: counter-clockwise hull from the lexicographically lowest point."""
    pts = sorted(set(map(tuple, points.tolist())))
    if len(pts) <= 2:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def half(seq: Iterable[tuple[float, ...]]) -> list[tuple[float, ...]]:
        out: list[tuple[float, ...]] = []
        for q in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (q[1] - ay) - (by - ay) * (q[0] - ax) > 0.0:  # strict left turn
                    break
                out.pop()
            out.append(q)
        return out

    return np.array(half(pts)[:-1] + half(reversed(pts))[:-1], dtype=float)
