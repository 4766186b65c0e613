"""The Frenet frame of a reference path: s along the path, d to its left.

The path is a C2 cubic spline through the waypoints, re-parameterised by arc length, so
`s` is metres along the curve. Cartesian → Frenet finds the foot point on the curve
(Newton on (r(s) − p)·r'(s) = 0 from the nearest dense sample), not the nearest waypoint.
Beyond either end the path continues as a straight line along the end tangent, so a
planning horizon that overruns the route stays well defined.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def wrap_angle(a: ArrayLike) -> Array:
    """Angle(s) wrapped to [−π, π) [rad]."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


class ReferencePath:
    """Arc-length parameterised C2 curve through map-frame waypoints [m]."""

    _NEWTON_STEPS = 8  # quadratic convergence from the nearest 0.25 m sample: ~1e-14 m after 3
    # A Newton step this small [m] leaves an error of order κ·step² ≪ 1e-12 m: stop there.
    _NEWTON_TOL = 1e-7

    def __init__(self, waypoints: ArrayLike, sample_spacing: float = 0.25):
        # scipy takes ~0.4 s to import: loaded with the first path, not with the message models that import
        # this module (`fcp status`, the containers' healthcheck, decode only)
        from scipy.interpolate import CubicSpline
        from scipy.spatial import cKDTree

        wp = np.asarray(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2:
            raise ValueError("waypoints must be an (n ≥ 2, 2) array of [x, y]")
        keep = np.r_[True, np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9]
        wp = wp[keep]
        if len(wp) < 2:
            raise ValueError("waypoints must span a non-zero distance")
        self.waypoints = wp
        chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
        by_chord = CubicSpline(chord, wp, axis=0, bc_type="not-a-knot" if len(wp) > 3 else "natural")
        # Arc length of the chord-parameterised spline on a fine grid, then refit on s.
        fine = np.linspace(0.0, chord[-1], max(2000, int(chord[-1] / 0.01)))
        speed = np.linalg.norm(by_chord(fine, 1), axis=1)
        arc = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))]
        self.length = float(arc[-1])
        n_knots = max(4, int(np.ceil(self.length / 0.5)) + 1)
        s_knots = np.linspace(0.0, self.length, n_knots)
        self._spline = CubicSpline(s_knots, by_chord(np.interp(s_knots, arc, fine)), axis=0)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        n_samples = max(2, int(np.ceil(self.length / sample_spacing)) + 1)
        self._sample_s = np.linspace(0.0, self.length, n_samples)
        self._tree = cKDTree(self._spline(self._sample_s))
        t0, t1 = self._unit_tangent(np.array([0.0, self.length]))
        self._ends = ((self._spline(0.0), t0), (self._spline(self.length), t1))

    # -- geometry along s ---------------------------------------------------------
    def _unit_tangent(self, s: Array) -> Array:
        d1 = self._d1(np.clip(s, 0.0, self.length))
        return d1 / np.linalg.norm(d1, axis=-1, keepdims=True)

    def point(self, s: ArrayLike) -> Array:
        """Map-frame point(s) r(s) [m], straight extension beyond the ends; shape (..., 2)."""
        s = np.asarray(s, dtype=float)
        inside = self._spline(np.clip(s, 0.0, self.length))
        (_, t0), (_, t1) = self._ends
        before = np.minimum(s, 0.0)[..., None]
        after = np.maximum(s - self.length, 0.0)[..., None]
        return inside + before * t0 + after * t1

    def heading(self, s: ArrayLike) -> Array:
        """Tangent heading ψ(s) [rad], constant beyond the ends."""
        t = self._unit_tangent(np.asarray(s, dtype=float))
        return np.arctan2(t[..., 1], t[..., 0])

    def curvature(self, s: ArrayLike) -> Array:
        """Signed curvature κ(s) [1/m] (left turn positive), 0 beyond the ends."""
        s = np.asarray(s, dtype=float)
        sc = np.clip(s, 0.0, self.length)
        d1, d2 = self._d1(sc), self._d2(sc)
        k = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / np.linalg.norm(d1, axis=-1) ** 3
        return np.where((s < 0.0) | (s > self.length), 0.0, k)

    def heading_changes(self, s_grid: ArrayLike) -> Array:
        """Δψ̄_k = ψ(s_{k+1}) − ψ(s_k) over a planning grid [rad]; length len(s_grid) − 1."""
        return wrap_angle(np.diff(self.heading(np.asarray(s_grid, dtype=float))))

    # -- frame conversions ----------------------------------------------------------
    def to_cartesian(self, s: ArrayLike, d: ArrayLike) -> Array:
        """(s, d) → map-frame [x, y] [m]; shape (..., 2)."""
        s = np.asarray(s, dtype=float)
        d = np.asarray(d, dtype=float)
        t = self._unit_tangent(s)
        normal = np.stack([-t[..., 1], t[..., 0]], axis=-1)
        return self.point(s) + d[..., None] * normal

    def to_frenet(self, xy: ArrayLike) -> tuple[Array, Array]:
        """Map-frame points (..., 2) → (s, d) [m] by the foot point on the curve."""
        p = np.asarray(xy, dtype=float)
        shape = p.shape[:-1]
        p = p.reshape(-1, 2)
        _, idx = self._tree.query(p)
        s = self._sample_s[idx]
        for _ in range(self._NEWTON_STEPS):
            r, d1, d2 = self._spline(s), self._d1(s), self._d2(s)
            diff = r - p
            f = np.einsum("ij,ij->i", diff, d1)
            fp = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", diff, d2)
            step = np.where(fp > 1e-9, f / np.where(fp > 1e-9, fp, 1.0), f)
            s = np.clip(s - step, 0.0, self.length)
            if np.abs(step).max(initial=0.0) <= self._NEWTON_TOL:
                break
        r = self._spline(s)
        t = self._unit_tangent(s)
        # Past an end the foot point lies on the straight extension.
        for end_s, (p_end, t_end) in zip((0.0, self.length), self._ends):
            at_end = np.isclose(s, end_s)
            if np.any(at_end):
                along = (p[at_end] - p_end) @ t_end
                beyond = along < 0.0 if end_s == 0.0 else along > 0.0
                sel = np.flatnonzero(at_end)[beyond]
                s[sel] = end_s + along[beyond]
                r[sel] = p_end + along[beyond, None] * t_end
                t[sel] = t_end
        diff = p - r
        d = t[:, 0] * diff[:, 1] - t[:, 1] * diff[:, 0]
        return s.reshape(shape), d.reshape(shape)

    def frenet_heading(self, yaw: ArrayLike, s: ArrayLike) -> Array:
        """Map-frame yaw → heading relative to the path tangent at s [rad]."""
        return wrap_angle(np.asarray(yaw, dtype=float) - self.heading(s))

    def map_yaw(self, heading: ArrayLike, s: ArrayLike) -> Array:
        """Heading relative to the path tangent at s → map-frame yaw [rad]."""
        return wrap_angle(np.asarray(heading, dtype=float) + self.heading(s))
