"""What the baseline planners share: the obstacle map, edge checks, costs and the planner shell.

Every baseline sees the world exactly as FCP does — the Data Processor's scene, with its
safety-augmented boxes and pedestrian hulls — and differs from FCP only in the local path
planner. The obstacles become an occupancy grid over (s, d) for the ego's *reference point*,
inflated the way the Boundary Generator inflates the corridor: every outline is dilated by the
ego half-length ℓ/2 along s and by the half-width w/2 + ego_margin across, and the road limits
are narrowed by w/2 + road_margin + ego_margin. A path is then a polyline in (s, d) that advances in s (the
Frenet frame's singularity at a heading of π/2 rules out anything else) whose every segment
stays in free cells.

Static obstacles are always occupied; dynamic ones are occupied at their current (perceived)
outline when `include_dynamic` is set — a geometric planner's snapshot. FCP instead carries
their predictions as a soft risk; the speed planner downstream handles them the same for all.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, Self, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.ndimage import maximum_filter

from common.frenet import ReferencePath
from common.model import (
    Array,
    Corridor,
    CycleResult,
    EgoState,
    FrenetScene,
    Partition,
    PathResult,
    PathStatus,
    PerceivedObject,
    RoadLimits,
    StageTimings,
)
from common.scenario import Scenario, Vehicle
from composition.config import PlannerConfig
from services.bounds.config import BoundsConfig
from services.optimizer.core import to_map
from services.perception_proc import core as perception
from services.perception_proc.config import PerceptionConfig

_SCALED_UNITS = ("[m]",)


class BaselineConfig(BaseModel):
    """Settings every baseline shares. Length defaults are for a full-size car."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cell_s: float = Field(0.1, gt=0, description="occupancy cell size along s [m]")
    cell_d: float = Field(0.05, gt=0, description="occupancy cell size along d [m]")
    max_heading: float = Field(
        np.pi / 4, gt=0, lt=np.pi / 2,
        description="largest |heading| of a path segment against the reference tangent, atan(Δd/Δs); "
        "π/4 is the diagonal of an 8-connected grid [rad]",
    )
    deviation_weight: float = Field(
        0.2, ge=0, description="cost per metre of s of being 1 m off the reference, added to the path length [1/m]"
    )
    include_dynamic: bool = Field(
        True, description="mark dynamic obstacles occupied at their current outline (else the speed planner alone "
        "handles them)",
    )

    def scaled(self, k: float) -> Self:
        """A copy with every length multiplied by k (k = 0.1 for the 1/10-scale MuSHR car).

        The deviation weight is per metre of s per metre of d against a length in metres, so it scales by 1/k.
        """
        if k <= 0:
            raise ValueError(f"scale factor must be positive, got {k}")
        fields = type(self).model_fields
        update = {n: getattr(self, n) * k for n, f in fields.items() if (f.description or "").endswith(_SCALED_UNITS)}
        update["deviation_weight"] = self.deviation_weight / k
        return self.model_copy(update=update)


# -- the obstacle map -----------------------------------------------------------------------
@dataclass(frozen=True)
class Occupancy:
    """Occupied cells for the ego's reference point: cell (i, j) covers
    s ∈ [s_lo + i·cell_s, s_lo + (i+1)·cell_s), d ∈ [d_lo + j·cell_d, …) [m]. Outside the grid is occupied."""

    s_lo: float
    d_lo: float
    cell_s: float
    cell_d: float
    occupied: NDArray[np.bool_]
    d_min: float  # lowest free d of the reference point (road limit + w/2) [m]
    d_max: float  # highest free d [m]

    def free(self, s: Array, d: Array) -> NDArray[np.bool_]:
        """True where the reference point at (s, d) is in a free cell (the grid's border cells are
        occupied, so a clipped index off the grid lands on an occupied one)."""
        ni, nj = self.occupied.shape
        i = np.clip(((np.asarray(s) - self.s_lo) * (1.0 / self.cell_s)).astype(np.intp), 0, ni - 1)
        j = np.clip(((np.asarray(d) - self.d_lo) * (1.0 / self.cell_d)).astype(np.intp), 0, nj - 1)
        return ~self.occupied[i, j]

    def segments_free(self, s0: Array | float, d0: Array | float, s1: Array | float, d1: Array | float
                      ) -> NDArray[np.bool_] | np.bool_:
        """True for each straight segment (s0, d0) → (s1, d1) whose points all lie in free cells (one bool for
        one segment of scalar ends).

        Sampled at most one cell apart along each axis, so no sample step skips a cell; what a
        step can clip between samples is a cell corner, within the half cell `occupancy` adds.
        """
        s0, d0 = np.asarray(s0, dtype=float), np.asarray(d0, dtype=float)
        ds, dd = np.asarray(s1, dtype=float) - s0, np.asarray(d1, dtype=float) - d0
        if ds.size == 0 or dd.size == 0:
            return np.zeros(np.broadcast_shapes(ds.shape, dd.shape), dtype=bool)
        cells = max(float(np.abs(ds).max()) / self.cell_s, float(np.abs(dd).max()) / self.cell_d)
        t = np.linspace(0.0, 1.0, max(2, int(cells) + 2))
        return self.free(s0[..., None] + ds[..., None] * t, d0[..., None] + dd[..., None] * t).all(axis=-1)

    def free_interval(self, s: float, d: float) -> tuple[float, float] | None:
        """The free run of cells [d_lo, d_hi] at s that contains d, None if (s, d) is occupied [m]."""
        i = int(np.floor((s - self.s_lo) / self.cell_s))
        j = int(np.floor((d - self.d_lo) / self.cell_d))
        ni, nj = self.occupied.shape
        if not (0 <= i < ni and 0 <= j < nj) or self.occupied[i, j]:
            return None
        col = self.occupied[i]
        below = np.flatnonzero(col[:j])
        above = np.flatnonzero(col[j + 1:])
        lo = below[-1] + 1 if below.size else 0
        hi = j + above[0] if above.size else nj - 1
        return (max(self.d_lo + lo * self.cell_d, self.d_min), min(self.d_lo + (hi + 1) * self.cell_d, self.d_max))

    def column_free(self, s: float) -> Array:
        """Centres d of the free cells at s [m]."""
        i = int(np.floor((s - self.s_lo) / self.cell_s))
        if not 0 <= i < self.occupied.shape[0]:
            return np.empty(0)
        j = np.flatnonzero(~self.occupied[i])
        return (self.d_lo + (j + 0.5) * self.cell_d).astype(np.float64, copy=False)

    @property
    def free_area(self) -> float:
        """Area of the free cells [m²]."""
        return float((~self.occupied).sum()) * self.cell_s * self.cell_d


def inside_polygon(poly: Array, pts: Array) -> NDArray[np.bool_]:
    """Even-odd test of (m, 2) points against a closed (n, 2) polygon (any orientation, need not be convex)."""
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    a, b = poly, np.roll(poly, -1, axis=0)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (crosses & (x < x_at)).sum(axis=1) % 2 == 1


def occupancy(scene: FrenetScene, ego: Vehicle, bounds: BoundsConfig, config: BaselineConfig,
              s_end: float) -> Occupancy:
    """The scene's obstacles as occupied cells for the reference point over s ∈ [s0, s_end].

    A cell is marked when its centre lies inside an outline or an edge point falls in it; the
    marks are then dilated by ℓ/2 + cell_s/2 along s and w/2 + ego_margin + cell_d/2 across (the
    half cell keeps the centre test conservative), and the road narrowed by w/2 + margins.
    """
    half_l = 0.5 * ego.length
    half_w = 0.5 * ego.width + bounds.ego_margin
    reach_s = int(np.ceil((half_l + 0.5 * config.cell_s) / config.cell_s))
    reach_d = int(np.ceil((half_w + 0.5 * config.cell_d) / config.cell_d))
    s0 = scene.grid.s0
    s_lo = s0 - (reach_s + 1) * config.cell_s
    d_lo = scene.road.right - (reach_d + 1) * config.cell_d
    ni = int(np.ceil((s_end - s_lo) / config.cell_s)) + reach_s + 2
    nj = int(np.ceil((scene.road.left - d_lo) / config.cell_d)) + reach_d + 2
    marks = np.zeros((ni, nj), dtype=bool)
    obstacles = scene.static + (scene.dynamic if config.include_dynamic else ())
    for ob in obstacles:
        outline = np.asarray(ob.outline, dtype=float)
        lo = np.floor((outline.min(axis=0) - (s_lo, d_lo)) / (config.cell_s, config.cell_d)).astype(int)
        hi = np.ceil((outline.max(axis=0) - (s_lo, d_lo)) / (config.cell_s, config.cell_d)).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, (ni - 1, nj - 1))
        if np.any(hi < lo):
            continue
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        centres = np.c_[s_lo + (ii.ravel() + 0.5) * config.cell_s, d_lo + (jj.ravel() + 0.5) * config.cell_d]
        inside = inside_polygon(outline, centres)
        marks[ii.ravel()[inside], jj.ravel()[inside]] = True
        pts = np.asarray(ob.points, dtype=float)
        if len(pts):
            pi = np.floor((pts[:, 0] - s_lo) / config.cell_s).astype(int)
            pj = np.floor((pts[:, 1] - d_lo) / config.cell_d).astype(int)
            ok = (pi >= 0) & (pi < ni) & (pj >= 0) & (pj < nj)
            marks[pi[ok], pj[ok]] = True
    occupied = maximum_filter(marks, size=(2 * reach_s + 1, 2 * reach_d + 1), mode="constant", cval=False)
    d_min = scene.road.right + bounds.road_margin + half_w
    d_max = scene.road.left - bounds.road_margin - half_w
    centres_d = d_lo + (np.arange(nj) + 0.5) * config.cell_d
    occupied[:, (centres_d < d_min) | (centres_d > d_max)] = True
    occupied[[0, -1], :] = True  # the border: lookups off the grid clip onto it
    occupied[:, [0, -1]] = True
    return Occupancy(s_lo=s_lo, d_lo=d_lo, cell_s=config.cell_s, cell_d=config.cell_d, occupied=occupied,
                     d_min=d_min, d_max=d_max)


def clear_start(occ: Occupancy, s: float, d: float, length: float) -> Occupancy:
    """A copy with the occupied run around (s, d) cleared over [s, s + length).

    Perception noise can put the ego's own reference point inside an inflated outline it is
    passing; FCP's bounded slack α lets it out, here the ego may leave within `length` [m].
    """
    if occ.free(np.array([s]), np.array([d]))[0]:
        return occ
    occupied = occ.occupied.copy()
    i0 = max(int(np.floor((s - occ.s_lo) / occ.cell_s)), 0)
    i1 = min(int(np.ceil((s + length - occ.s_lo) / occ.cell_s)), occupied.shape[0])
    j = int(np.clip(np.floor((d - occ.d_lo) / occ.cell_d), 0, occupied.shape[1] - 1))
    for i in range(i0, i1):
        col = occupied[i]
        if not col[j]:
            continue
        free = np.flatnonzero(~col)
        lo = free[free < j].max() + 1 if (free < j).any() else 0
        hi = free[free > j].min() if (free > j).any() else len(col)
        col[lo:hi] = False
    return Occupancy(s_lo=occ.s_lo, d_lo=occ.d_lo, cell_s=occ.cell_s, cell_d=occ.cell_d, occupied=occupied,
                     d_min=occ.d_min, d_max=occ.d_max)


def deviation_integral(d0: Array | float, d1: Array | float, ds: Array | float) -> Array:
    """∫|d| ds along straight pieces from d0 to d1 over ds [m²] (exact where d changes sign)."""
    d0, d1, ds = (np.asarray(a, dtype=float) for a in (d0, d1, ds))
    same = d0 * d1 >= 0.0
    span = np.abs(d1 - d0)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = (d0**2 + d1**2) / (2.0 * np.where(span > 0, span, 1.0))
    return np.where(same, 0.5 * (np.abs(d0) + np.abs(d1)), crossing) * ds


def edge_cost(s0: Array | float, d0: Array | float, s1: Array | float, d1: Array | float, weight: float) -> Array:
    """Cost of straight pieces: length + weight·∫|d| ds [m], the same either way along the piece."""
    ds = np.abs(np.asarray(s1, dtype=float) - s0)
    return np.hypot(ds, np.asarray(d1, dtype=float) - d0) + weight * deviation_integral(d0, d1, ds)


def goal_point(occ: Occupancy, s_end: float, s_start: float) -> tuple[float, float] | None:
    """Where the sampling planners aim: the free d nearest the reference (d = 0) at the farthest
    s ≤ s_end with a free cell, scanning back at cell_s; None if no column ahead is free."""
    s = s_end
    while s > s_start:
        d = occ.column_free(s)
        if d.size:
            return s, float(d[np.argmin(np.abs(d))])
        s -= occ.cell_s
    return None


# -- the planner shell ----------------------------------------------------------------------
@dataclass(frozen=True)
class Search:
    """What a baseline's search returns: a polyline in (s, d) from the ego, s strictly increasing.

    `complete` when it reaches the horizon end; otherwise it ends where the search got furthest
    and `reached_s` says where that is [m].
    """

    s: Array
    d: Array
    complete: bool
    reached_s: float
    cost: float
    iterations: int
    message: str = ""


def densify(s: Array, d: Array, step: float) -> tuple[Array, Array]:
    """The same polyline with extra points so no piece is longer than `step` along s [m]."""
    out_s, out_d = [s[:1]], [d[:1]]
    for k in range(len(s) - 1):
        m = max(1, int(np.ceil((s[k + 1] - s[k]) / step - 1e-9)))
        t = np.arange(1, m + 1) / m
        out_s.append(s[k] + (s[k + 1] - s[k]) * t)
        out_d.append(d[k] + (d[k + 1] - d[k]) * t)
    return np.concatenate(out_s), np.concatenate(out_d)


def frenet_angles(s: Array, d: Array, lr: float) -> tuple[Array, Array]:
    """Heading φ_k of each segment against the tangent [rad] (the last knot keeps the last segment's),
    and the bicycle model's u_k that turns φ_k into φ_{k+1} over Δs_k:
    Δφ = Δs/ℓr · sin u / cos(φ + u)  ⇔  tan u = c·cos φ / (1 + c·sin φ), c = ℓr·Δφ/Δs."""
    ds = np.diff(s)
    seg = np.arctan2(np.diff(d), ds)
    phi = np.r_[seg, seg[-1:]] if seg.size else np.zeros(len(s))
    c = lr * np.diff(phi) / np.where(ds > 1e-12, ds, np.inf)
    u = np.arctan2(c * np.cos(phi[:-1]), 1.0 + c * np.sin(phi[:-1]))
    return phi, u


C = TypeVar("C", bound=BaselineConfig)  # a planner's own config


class BaselinePlanner(Generic[C]):
    """A local path planner with FCP's Data Processor in front and the Path type behind.

    Subclasses implement `default_config()` and `search(occ, scene, s_end)`; `step` is the LocalPlanner
    protocol of `composition.closed_loop`.
    """

    name = "baseline"

    def __init__(self, config: C, ego: Vehicle, ref: ReferencePath, road: RoadLimits,
                 perception_config: PerceptionConfig, bounds_config: BoundsConfig):
        self.config = config
        self.ego = ego
        self.ref = ref
        self.road = road
        self.perception = perception_config
        self.bounds = bounds_config

    @classmethod
    def for_scenario(cls, scenario: Scenario, config: C | None = None, **kwargs: object) -> Self:
        """Built like FCP's `Planner.for_scenario`: the stage configs scaled to the vehicle."""
        vehicle = scenario.ego.vehicle
        stages = PlannerConfig.for_vehicle(vehicle)
        config = config or cls.default_config()
        if vehicle.scale != 1.0:
            config = config.scaled(vehicle.scale)
        ref = ReferencePath(scenario.reference_path.waypoints)
        road = scenario.road.limits()
        return cls(config, vehicle, ref, road, stages.perception, stages.bounds, **kwargs)

    @classmethod
    def default_config(cls) -> C:
        raise NotImplementedError

    def search(self, occ: Occupancy, scene: FrenetScene, s_end: float) -> Search:
        raise NotImplementedError

    def step(self, objects: Sequence[PerceivedObject], ego: EgoState) -> CycleResult:
        """One planning cycle: DP, the obstacle map, the search, the map-frame path."""
        t0 = time.perf_counter()
        scene = perception.process(objects, ego, self.ref, self.road, self.perception)
        t1 = time.perf_counter()
        grid = scene.grid
        s_end = grid.s0 + (grid.n - 1) * grid.ds
        occ = occupancy(scene, self.ego, self.bounds, self.config, s_end)
        occ = clear_start(occ, scene.ego.s, scene.ego.d, grid.ds)
        found = self.search(occ, scene, s_end)
        s, d = found.s, found.d
        if len(s) < 2:
            # not a single free move: hold d for one knot, the corridor is blocked beyond the ego
            s, d = np.r_[s, s[0] + grid.ds], np.r_[d, d[0]]
        # an incomplete search's path ends where it got furthest (the tracker stops before its end)
        s, d = densify(s, d, grid.ds)
        phi, u = frenet_angles(s, d, self.ego.lr)
        path = to_map(s, d, phi, u, self.ref)
        corridor = _corridor(occ, grid.s, s, d, None if found.complete else found.reached_s)
        t2 = time.perf_counter()
        result = PathResult(
            status=PathStatus.OPTIMAL if found.complete else PathStatus.FALLBACK,
            path=path, cost=found.cost, iterations=found.iterations, solve_ms=(t2 - t1) * 1e3,
            solver=self.name, message=found.message, stop_s=corridor.first_blocked_s,  # as the optimizer publishes it
        )
        return CycleResult(scene, _sides(scene, s, d, self.name), corridor, result,
                           StageTimings(perception_proc=(t1 - t0) * 1e3, optimizer=(t2 - t1) * 1e3))


def _corridor(occ: Occupancy, knots: Array, s: Array, d: Array, reached_s: float | None) -> Corridor:
    """The free run around the path at each knot (what bounds the path, for plots and the tracker);
    blocked past the point the search reached."""
    dk = np.interp(knots, s, d)
    lb = np.full(len(knots), occ.d_min)
    ub = np.full(len(knots), occ.d_max)
    for k, (sk, d_k) in enumerate(zip(knots.tolist(), dk.tolist())):
        run = occ.free_interval(sk, d_k)
        if run is not None:
            lb[k], ub[k] = run
    blocked = np.zeros(len(knots), dtype=bool) if reached_s is None else knots > reached_s + 1e-9
    return Corridor(s=np.asarray(knots, dtype=float), d_lb=lb, d_ub=ub, blocked=blocked)


def _sides(scene: FrenetScene, s: Array, d: Array, name: str) -> Partition:
    """Which side the path passed each static obstacle on, as a Partition (for logs and plots)."""
    lower: list[str] = []
    upper: list[str] = []
    for ob in scene.static:
        if ob.s < s[0] or ob.s > s[-1]:
            continue
        (lower if float(np.interp(ob.s, s, d)) > ob.d else upper).append(ob.id)
    return Partition(lower=tuple(lower), upper=tuple(upper), risk=(), blocked=(), policy=name)
