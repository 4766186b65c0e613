"""Boundary Generator (BG): the corridor d_lb[k] ≤ d ≤ d_ub[k] from the DG's partition.

Pure: numpy in, a `Corridor` out. Paper Sec. III-C, Algorithm 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from common.model import Array, Corridor, FrenetObstacle, FrenetScene, Grid, Partition
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig

_NO_POINTS = np.empty((0, 2))


def corridor(scene: FrenetScene, partition: Partition, ego: Vehicle, config: BoundsConfig) -> Corridor:
    """Algorithm 1 of the paper: one vectorised pass over the obstacle points, O(N_o).

    Starting from the road limits at each knot (narrowed by `road_margin`), every edge point p = [p_s, p_d]
    of an obstacle in 𝒪^lb raises d_lb at knot ind = ⌊(p_s − s0)/Δs⌋ and, for the obstacle
    corner between two knots, at ind + 1; points of 𝒪^ub lower d_ub likewise. Points with
    ind outside 0..N−1 (before s0 or beyond the horizon) are ignored. The road/obstacle
    bounds are then shifted by the ego half-width w/2 + `ego_margin` so they bound the
    ego's reference point.

    The paper's pseudo-code assigns d_lb[ind+1] = p_d unconditionally (and only when p_d
    raised d_lb[ind]); we take max(d_lb[ind+1], p_d) for every point instead, the extremum
    the text describes, which makes the result independent of the point order.

    `blocked[k]` is true where d_lb[k] > d_ub[k], or where knot k lies within the s-range of an
    obstacle in `partition.blocked` (extended to the next knot by the same corner rule); a blocked
    obstacle also bounds d from the side the ego is on (below the ego's d: d_lb, else d_ub). Risk-set
    and dynamic obstacles do not bound the corridor; ids not among `scene.static` are ignored.
    """
    grid = scene.grid
    static = {o.id: o for o in scene.static}
    road_right, road_left = scene.road.at(grid.s)  # the road's limits where each knot lies
    d_lb = road_right + config.road_margin
    d_ub = road_left - config.road_margin
    # a blocked obstacle still bounds the corridor on the ego's side, so the path up to the stop
    # never aims through it
    below_ego = tuple(i for i in partition.blocked if i in static and static[i].d < scene.ego.d)
    above_ego = tuple(i for i in partition.blocked if i in static and static[i].d >= scene.ego.d)
    _raise_bound(d_lb, _points(static, partition.lower + below_ego), grid, np.maximum)
    _raise_bound(d_ub, _points(static, partition.upper + above_ego), grid, np.minimum)
    reach = _dilation_knots(ego, grid, config)
    if reach:
        # the ego's front and rear reach ℓ/2 beyond its reference point along s
        d_lb = maximum_filter1d(d_lb, size=2 * reach + 1, mode="nearest")
        d_ub = minimum_filter1d(d_ub, size=2 * reach + 1, mode="nearest")

    half = 0.5 * ego.width + config.ego_margin
    d_lb += half
    d_ub -= half
    blocked = (d_lb > d_ub) | _blocked_knots(static, partition.blocked, grid, reach)
    return Corridor(s=grid.s, d_lb=d_lb, d_ub=d_ub, blocked=blocked)


def _points(static: dict[str, FrenetObstacle], ids: tuple[str, ...]) -> Array:
    """All edge points [s, d] of the known obstacles among `ids`, stacked (N_o, 2)."""
    arrays = [static[i].points for i in ids if i in static]
    return np.concatenate(arrays, axis=0) if arrays else _NO_POINTS


def _raise_bound(bound: Array, points: Array, grid: Grid, op: np.ufunc) -> None:
    """Tighten `bound` in place with `op` (np.maximum for d_lb, np.minimum for d_ub)."""
    if points.shape[0] == 0:
        return
    ind = np.floor((points[:, 0] - grid.s0) / grid.ds)
    inside = (ind >= 0) & (ind <= grid.n - 1)
    k = ind[inside].astype(np.intp)
    d = points[inside, 1]
    op.at(bound, k, d)
    # corner handling: the obstacle edge between knots k and k+1 also bounds knot k+1
    corner = k <= grid.n - 2
    op.at(bound, k[corner] + 1, d[corner])


def _dilation_knots(ego: Vehicle, grid: Grid, config: BoundsConfig) -> int:
    """Knots the ego half-length spans, ⌈(ℓ/2)/Δs⌉; 0 without longitudinal dilation."""
    return int(np.ceil(0.5 * ego.length / grid.ds - 1e-9)) if config.longitudinal_dilation else 0


def _blocked_knots(static: dict[str, FrenetObstacle], ids: tuple[str, ...], grid: Grid,
                   reach: int = 0) -> NDArray[np.bool_]:
    """Knots within the s-range [ind(s_min), ind(s_max) + 1] of the blocking obstacles."""
    obstacles = [static[i] for i in ids if i in static and static[i].points.shape[0] > 0]
    if not obstacles:
        return np.zeros(grid.n, dtype=bool)
    s_range = np.array([(o.s_min, o.s_max) for o in obstacles])
    ind = np.floor((s_range - grid.s0) / grid.ds)
    lo = np.maximum(ind[:, 0] - reach, 0)
    hi = np.minimum(ind[:, 1] + 1 + reach, grid.n - 1)
    # an obstacle ending before s0 (ind(s_max) < 0) touches no knot, as its points would not
    hi = np.where(ind[:, 1] < 0, -1, hi)
    keep = lo <= hi
    # interval marking via a difference array: +1 at the start, −1 past the end
    marks = np.zeros(grid.n + 1, dtype=np.intp)
    np.add.at(marks, lo[keep].astype(np.intp), 1)
    np.add.at(marks, hi[keep].astype(np.intp) + 1, -1)
    return np.cumsum(marks[:-1]) > 0
