"""Where the path must end: the first knot at which the ego's footprint, driven along the path, would touch a static
obstacle, and the stop a blocked corridor or a BLOCKED path sets. Pure."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.geometry import box_corners, convex_overlaps
from common.model import FrenetObstacle, Path, PathResult, PathStatus
from services.tracker.profile import _Track


@dataclass(frozen=True)
class StaticHit:
    """Where the ego, driven along the path, would first touch a static obstacle."""

    s: float  # the ego's s there [m]
    obstacle_id: str


def first_static_hit(
    path: Path, track: _Track, obstacles: Sequence[FrenetObstacle], length: float, width: float, margin: float
) -> StaticHit | None:
    """First knot ahead of the ego where its footprint, grown by `margin` on every side and posed at
    the knot (s_k, d_k, φ_k), overlaps an obstacle's perceived footprint; None when the path clears them.

    The last safety net behind a wrong decision or a path through an obstacle: the check is in the
    Frenet frame the path and footprints share. Knots are ≤ Δs apart, far less than the ego's
    length, so footprints at consecutive knots cover the swept area. A knot whose centre is
    farther from an obstacle's than the two bounding radii is skipped before the overlap test.
    """
    k = np.arange(track.k0, len(track.s))
    if k.size == 0 or not obstacles:
        return None
    s, d = track.s[k], np.asarray(path.d, dtype=float)[k]
    shapes = [np.asarray(o.footprint if o.footprint is not None and len(o.footprint) else o.outline, dtype=float)
              for o in obstacles]
    centres = np.array([sh.mean(axis=0) for sh in shapes])
    radii = np.array([float(np.hypot(*(sh - c).T).max()) for sh, c in zip(shapes, centres)])
    reach = 0.5 * math.hypot(length, width) + math.sqrt(2.0) * margin
    near = np.hypot(s[:, None] - centres[None, :, 0], d[:, None] - centres[None, :, 1]) <= reach + radii[None, :]
    if not near.any():
        return None
    boxes = box_corners(s, d, np.asarray(path.phi, dtype=float)[k], length + 2.0 * margin, width + 2.0 * margin)
    best: tuple[float, int] | None = None
    # one overlap batch per outline size: the (knot, obstacle) pairs that passed the prefilter
    for size in {len(sh) for sh in shapes}:
        knot, ob = np.nonzero(near & np.array([len(sh) == size for sh in shapes])[None, :])
        if knot.size == 0:
            continue
        hit = convex_overlaps(boxes[knot], np.array([shapes[i] for i in ob]))
        if hit.any():
            first = int(np.argmax(hit))  # pairs come knot by knot, so the first hit is the nearest knot
            if best is None or s[knot[first]] < best[0]:
                best = (float(s[knot[first]]), int(ob[first]))
    return None if best is None else StaticHit(s=best[0], obstacle_id=obstacles[best[1]].id)


def stop_point(result: PathResult, corridor_stop_s: float | None) -> float | None:
    """Where the path must end [m]: the corridor's first blocked knot or, for a BLOCKED result, the
    PO's stop_s, whichever comes first; None when neither closes the path."""
    stops = [v for v in (corridor_stop_s, result.stop_s if result.status is PathStatus.BLOCKED else None)
             if v is not None]
    return min(stops) if stops else None
