"""Boundary Generator core: Algorithm 1 against a sequential reference, corners, blocking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from common.model import (
    EgoFrenet,
    FrenetObstacle,
    FrenetScene,
    Grid,
    ObstacleKind,
    Partition,
    RoadLimits,
)
from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.bounds.core import corridor

EGO = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROAD = RoadLimits(right=-2.5, left=5.25)
GRID = Grid(s0=10.0, ds=1.0, n=20)
HALF = 0.5 * EGO.width


def obstacle(oid: str, points: np.ndarray | list, *, dynamic: bool = False) -> FrenetObstacle:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return FrenetObstacle(
        id=oid,
        kind=ObstacleKind.VEHICLE,
        members=(oid,),
        s=float(pts[:, 0].mean()) if len(pts) else 0.0,
        d=float(pts[:, 1].mean()) if len(pts) else 0.0,
        heading=0.0,
        speed=0.0,
        vs=0.0,
        vd=0.0,
        outline=pts,
        points=pts,
        footprint=pts,
        dynamic=dynamic,
    )


def box(oid: str, s_min: float, s_max: float, d_min: float, d_max: float, step: float = 0.25) -> FrenetObstacle:
    """Edge points of an axis-aligned Frenet box, interpolated every `step` metres."""
    s = np.linspace(s_min, s_max, max(2, math.ceil((s_max - s_min) / step) + 1))
    d = np.linspace(d_min, d_max, max(2, math.ceil((d_max - d_min) / step) + 1))
    edges = [
        np.column_stack([s, np.full_like(s, d_min)]),
        np.column_stack([s, np.full_like(s, d_max)]),
        np.column_stack([np.full_like(d, s_min), d]),
        np.column_stack([np.full_like(d, s_max), d]),
    ]
    return obstacle(oid, np.vstack(edges))


def scene(
    *static: FrenetObstacle, dynamic: tuple[FrenetObstacle, ...] = (), grid: Grid = GRID, road: RoadLimits = ROAD
) -> FrenetScene:
    return FrenetScene(
        ego=EgoFrenet(s=grid.s0, d=0.0, phi=0.0, speed=5.0), static=static, dynamic=dynamic, grid=grid, road=road
    )


def partition(lower=(), upper=(), risk=(), blocked=()) -> Partition:
    return Partition(lower=tuple(lower), upper=tuple(upper), risk=tuple(risk), blocked=tuple(blocked), policy="test")


def reference(
    lower: list[np.ndarray], upper: list[np.ndarray], road: RoadLimits, grid: Grid, ego: Vehicle, cfg: BoundsConfig,
    blocked: tuple[list[np.ndarray], float] = ([], 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Algorithm 1 as the paper's sequential loop, point by point, then the knots it leaves blocked.

    The corner assignment takes the max (min for d_ub) and runs for every point in range, not only
    for points that raised d_lb[ind]: nested under that test it would depend on the point order.
    With `longitudinal_dilation` every knot then takes the tightest bound within the ego half-length
    ⌈(ℓ/2)/Δs⌉ knots either side (the ego's body reaches that far). `blocked`: the points of the blocked
    obstacles and the ego's d; each bounds the side the ego is on (its mean d below the ego's: d_lb) and
    blocks the knots from ind(s_min) to ind(s_max) + 1, widened by the same reach.
    """
    d_lb = [road.right + cfg.road_margin] * grid.n
    d_ub = [road.left - cfg.road_margin] * grid.n
    blocked_points, ego_d = blocked
    lower = lower + [p for p in blocked_points if p[:, 1].mean() < ego_d]
    upper = upper + [p for p in blocked_points if p[:, 1].mean() >= ego_d]
    for points, bound, better in ((lower, d_lb, lambda a, b: a > b), (upper, d_ub, lambda a, b: a < b)):
        for obs in points:
            for p_s, p_d in obs:
                ind = math.floor((p_s - grid.s0) / grid.ds)
                if not 0 <= ind <= grid.n - 1:
                    continue
                if better(p_d, bound[ind]):
                    bound[ind] = p_d
                if ind <= grid.n - 2 and better(p_d, bound[ind + 1]):  # obstacle corners handling
                    bound[ind + 1] = p_d
    reach = math.ceil(0.5 * ego.length / grid.ds - 1e-9) if cfg.longitudinal_dilation else 0
    near = [range(max(0, k - reach), min(grid.n, k + reach + 1)) for k in range(grid.n)]
    d_lb = [max(d_lb[j] for j in near[k]) for k in range(grid.n)]
    d_ub = [min(d_ub[j] for j in near[k]) for k in range(grid.n)]
    half = 0.5 * ego.width + cfg.ego_margin
    lb, ub = np.array(d_lb) + half, np.array(d_ub) - half
    closed = lb > ub
    for pts in blocked_points:
        first = math.floor((pts[:, 0].min() - grid.s0) / grid.ds)
        last = math.floor((pts[:, 0].max() - grid.s0) / grid.ds)
        for k in range(grid.n):
            closed[k] |= last >= 0 and first - reach <= k <= last + 1 + reach
    return lb, ub, closed


point_sets = st.lists(
    st.lists(
        st.tuples(
            st.floats(-5.0, 35.0, allow_nan=False),  # from before s0 to beyond the horizon
            st.floats(-4.0, 6.0, allow_nan=False),
        ),
        min_size=1,
        max_size=12,
    ),
    max_size=4,
)


@settings(max_examples=150, deadline=None)
@given(
    lower=point_sets,
    upper=point_sets,
    blocked=point_sets,
    s0=st.floats(-3.0, 3.0),
    ds=st.sampled_from([0.3, 0.5, 1.0, 2.0]),
    n=st.integers(1, 25),
    road_margin=st.floats(0.0, 0.5),
    ego_margin=st.floats(0.0, 0.5),
    dilation=st.booleans(),  # on: the production default (BoundsConfig()); off: the paper's Algorithm 1 alone
)
def test_vectorised_pass_matches_sequential_reference(lower, upper, blocked, s0, ds, n, road_margin, ego_margin,
                                                      dilation):
    grid = Grid(s0=s0, ds=ds, n=n)
    cfg = BoundsConfig(road_margin=road_margin, ego_margin=ego_margin, longitudinal_dilation=dilation)
    lo = [obstacle(f"lo{i}", p) for i, p in enumerate(lower)]
    up = [obstacle(f"up{i}", p) for i, p in enumerate(upper)]
    bl = [obstacle(f"bl{i}", p) for i, p in enumerate(blocked)]
    result = corridor(
        scene(*lo, *up, *bl, grid=grid),
        partition(lower=[o.id for o in lo], upper=[o.id for o in up], blocked=[o.id for o in bl]), EGO, cfg,
    )
    want_lb, want_ub, want_blocked = reference(
        [np.asarray(p) for p in lower], [np.asarray(p) for p in upper], ROAD, grid, EGO, cfg,
        blocked=([np.asarray(p) for p in blocked], 0.0),  # scene(): the ego at d = 0
    )
    np.testing.assert_allclose(result.d_lb, want_lb, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.d_ub, want_ub, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result.blocked, want_blocked)
    np.testing.assert_allclose(result.s, grid.s)


@settings(max_examples=50, deadline=None)
@given(
    points=st.lists(st.tuples(st.floats(9.0, 31.0), st.floats(-2.0, 4.0)), min_size=2, max_size=30),
    seed=st.integers(0, 2**32 - 1),
    config=st.sampled_from([BoundsConfig(), BoundsConfig(road_margin=0.0, longitudinal_dilation=False)]),
)
def test_result_does_not_depend_on_point_order(points, seed, config):
    pts = np.asarray(points)
    shuffled = np.random.default_rng(seed).permutation(pts)
    a = corridor(scene(obstacle("o", pts)), partition(lower=["o"]), EGO, config)
    b = corridor(scene(obstacle("o", shuffled)), partition(lower=["o"]), EGO, config)
    np.testing.assert_array_equal(a.d_lb, b.d_lb)
    np.testing.assert_array_equal(a.blocked, b.blocked)


def test_empty_partition_gives_road_limits_minus_half_width():
    result = corridor(scene(), partition(), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)
    np.testing.assert_allclose(result.d_ub, ROAD.left - HALF)
    assert not result.blocked.any()
    assert result.first_blocked_s is None
    assert result.s.shape == result.d_lb.shape == result.d_ub.shape == result.blocked.shape == (GRID.n,)


def test_the_default_road_margin_fits_within_the_governors_kept_gap_margin():
    # a gap beside the road edge that the Decision Governor still calls fitting (even with the smaller margin
    # of a side already taken) leaves an open corridor, at least kept_gap_margin − road_margin wide
    from services.decision.config import DecisionConfig

    kept = DecisionConfig().kept_gap_margin
    assert 0.0 < BoundsConfig().road_margin < kept <= DecisionConfig().gap_margin
    gap = obstacle("o", [[s, -2.5 + EGO.width + kept] for s in (14.0, 15.0)])
    result = corridor(scene(gap), partition(lower=[], upper=["o"]), EGO, BoundsConfig(longitudinal_dilation=False))
    assert not result.blocked.any()
    k = np.flatnonzero((result.s >= 14.0) & (result.s <= 15.0))
    assert np.all(result.d_ub[k] - result.d_lb[k] >= kept - BoundsConfig().road_margin - 1e-9)


def test_margins_narrow_the_corridor():
    cfg = BoundsConfig(road_margin=0.3, ego_margin=0.2, longitudinal_dilation=False)
    result = corridor(scene(), partition(), EGO, cfg)
    np.testing.assert_allclose(result.d_lb, ROAD.right + 0.3 + HALF + 0.2)
    np.testing.assert_allclose(result.d_ub, ROAD.left - 0.3 - HALF - 0.2)


def test_point_between_knots_bounds_both_neighbouring_knots():
    # s = 13.4 lies between knots 3 (s=13) and 4 (s=14) of GRID
    result = corridor(scene(obstacle("o", [[13.4, 0.7]])), partition(lower=["o"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    expected = np.full(GRID.n, ROAD.right + HALF)
    expected[[3, 4]] = 0.7 + HALF
    np.testing.assert_allclose(result.d_lb, expected)


def test_upper_point_between_knots_bounds_both_neighbouring_knots():
    result = corridor(scene(obstacle("o", [[13.4, 2.0]])), partition(upper=["o"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    expected = np.full(GRID.n, ROAD.left - HALF)
    expected[[3, 4]] = 2.0 - HALF
    np.testing.assert_allclose(result.d_ub, expected)
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)


def test_point_at_last_knot_does_not_index_past_the_end():
    last = GRID.s0 + (GRID.n - 1) * GRID.ds
    result = corridor(scene(obstacle("o", [[last + 0.5, 1.0]])), partition(lower=["o"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    expected = np.full(GRID.n, ROAD.right + HALF)
    expected[-1] = 1.0 + HALF
    np.testing.assert_allclose(result.d_lb, expected)


@pytest.mark.parametrize(
    "s", [GRID.s0 - 0.5, GRID.s0 - 3.0, GRID.s0 + GRID.n * GRID.ds, GRID.s0 + GRID.n * GRID.ds + 7.0]
)
def test_points_outside_the_horizon_are_ignored(s):
    result = corridor(scene(obstacle("o", [[s, 1.0]])), partition(lower=["o"], upper=["o"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)
    np.testing.assert_allclose(result.d_ub, ROAD.left - HALF)


def test_lower_bound_takes_the_highest_point_per_knot():
    pts = [[12.0, 0.2], [12.5, 1.1], [12.9, 0.4]]  # all at knot 2, corners at knot 3
    result = corridor(scene(obstacle("o", pts)), partition(lower=["o"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_allclose(result.d_lb[[2, 3]], 1.1 + HALF)
    np.testing.assert_allclose(result.d_lb[[1, 4]], ROAD.right + HALF)


def test_box_obstacles_shape_the_corridor():
    parked = box("parked", 14.5, 19.5, -2.5, -0.3)
    oncoming_lane = box("wall", 16.0, 18.0, 2.0, 5.25)
    result = corridor(scene(parked, oncoming_lane), partition(lower=["parked"], upper=["wall"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    k = np.arange(GRID.n)
    in_parked = (k >= 4) & (k <= 10)  # floor(4.5)=4 .. floor(9.5)+1=10
    np.testing.assert_allclose(result.d_lb[in_parked], -0.3 + HALF)
    np.testing.assert_allclose(result.d_lb[~in_parked], ROAD.right + HALF)
    in_wall = (k >= 6) & (k <= 9)  # 6 .. 8+1
    np.testing.assert_allclose(result.d_ub[in_wall], 2.0 - HALF)
    np.testing.assert_allclose(result.d_ub[~in_wall], ROAD.left - HALF)
    assert not result.blocked.any()


def test_crossing_bounds_are_reported_blocked():
    low = box("low", 15.0, 17.0, -2.5, 1.0)
    high = box("high", 16.0, 20.0, 1.5, 5.25)  # 0.5 m between them, ego 1.8 m wide
    result = corridor(scene(low, high), partition(lower=["low"], upper=["high"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_array_equal(np.flatnonzero(result.blocked), [6, 7, 8])  # s-overlap 16..17 (+corner)
    assert (result.d_lb[result.blocked] > result.d_ub[result.blocked]).all()
    assert result.first_blocked_s == pytest.approx(16.0)


def test_blocked_obstacle_marks_its_knots():
    wall = box("wall", 13.5, 16.2, -3.0, 6.0)
    result = corridor(scene(wall), partition(blocked=["wall"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_array_equal(np.flatnonzero(result.blocked), [3, 4, 5, 6, 7])  # floor(3.5)..floor(6.2)+1
    # the wall's centre (d = 1.5) is above the ego's d = 0: it bounds d_ub at its knots, d_lb stays the road's
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)
    free = ~result.blocked
    np.testing.assert_allclose(result.d_ub[free], ROAD.left - HALF)
    assert (result.d_ub[result.blocked] <= -3.0 - HALF + 1e-9).all()


def test_blocked_obstacle_bounds_the_side_the_ego_is_on():
    """The path up to a stop never aims through a blocked obstacle: it bounds d from the ego's side."""
    below = box("below", 13.5, 16.2, -2.5, -0.5)  # centre d = −1.5 < the ego's d = 0
    result = corridor(scene(below), partition(blocked=["below"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    k = np.flatnonzero(result.blocked)
    np.testing.assert_array_equal(k, [3, 4, 5, 6, 7])
    np.testing.assert_allclose(result.d_lb[k], -0.5 + HALF)
    np.testing.assert_allclose(result.d_ub, ROAD.left - HALF)


@pytest.mark.parametrize(
    ("s_min", "s_max", "knots"),
    [
        (5.0, 9.5, []),  # entirely before s0
        (5.0, 10.2, [0, 1]),  # starts before s0
        (27.5, 40.0, [17, 18, 19]),  # runs past the horizon
        (30.0, 35.0, []),  # entirely beyond
    ],
)
def test_blocked_obstacle_is_clipped_to_the_horizon(s_min, s_max, knots):
    wall = box("wall", s_min, s_max, -1.0, 1.0)
    result = corridor(scene(wall), partition(blocked=["wall"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_array_equal(np.flatnonzero(result.blocked), knots)


def test_risk_dynamic_and_unknown_obstacles_are_not_bounds():
    risky = box("risky", 12.0, 16.0, -0.5, 0.5)
    moving = box("moving", 12.0, 16.0, 1.0, 2.0)
    moving = obstacle("moving", moving.points, dynamic=True)
    result = corridor(
        scene(risky, dynamic=(moving,)),
        partition(lower=["moving", "ghost"], upper=["ghost2"], risk=["risky"], blocked=["ghost3"]),
        EGO,
        BoundsConfig(road_margin=0.0, longitudinal_dilation=False),
    )
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)
    np.testing.assert_allclose(result.d_ub, ROAD.left - HALF)
    assert not result.blocked.any()


def test_obstacle_without_points_is_harmless():
    empty = obstacle("empty", np.empty((0, 2)))
    result = corridor(scene(empty), partition(lower=["empty"], blocked=["empty"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    np.testing.assert_allclose(result.d_lb, ROAD.right + HALF)
    assert not result.blocked.any()


def test_config_is_frozen_strict_and_scales_lengths():
    cfg = BoundsConfig(road_margin=0.5, ego_margin=0.3)
    small = cfg.scaled(0.1)
    assert small.road_margin == pytest.approx(0.05)
    assert small.ego_margin == pytest.approx(0.03)
    with pytest.raises(ValidationError):
        BoundsConfig(margin=1.0)
    with pytest.raises(ValidationError):
        cfg.road_margin = 1.0


def test_longitudinal_dilation_covers_the_ego_half_length():
    # A pedestrian-sized point at s = 13.4 bounds knots 3 and 4 by Algorithm 1; the ego's front and rear
    # reach ℓ/2 = 2.25 m, i.e. ⌈2.25⌉ = 3 knots further each way.
    ped = obstacle("p", [[13.4, 0.7]])
    plain = corridor(scene(ped), partition(lower=["p"]), EGO, BoundsConfig(road_margin=0.0, longitudinal_dilation=False))
    wide = corridor(scene(ped), partition(lower=["p"]), EGO, BoundsConfig(road_margin=0.0))
    assert np.flatnonzero(plain.d_lb > ROAD.right + HALF).tolist() == [3, 4]
    assert np.flatnonzero(wide.d_lb > ROAD.right + HALF).tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    np.testing.assert_allclose(wide.d_lb[0:8], 0.7 + HALF)
    blocked = corridor(scene(ped), partition(blocked=["p"]), EGO, BoundsConfig(road_margin=0.0))
    assert np.flatnonzero(blocked.blocked).tolist() == [0, 1, 2, 3, 4, 5, 6, 7]


def test_road_limits_varying_along_s_reach_the_corridor():
    # the road narrows from [-2.5, 5.25] at s = 10 to [-1.0, 2.0] at s = 20, then holds
    road = RoadLimits.along([10.0, 20.0], [-2.5, -1.0], [5.25, 2.0])
    cfg = BoundsConfig(road_margin=0.2)
    result = corridor(scene(road=road), partition(), EGO, cfg)
    right, left = road.at(GRID.s)
    np.testing.assert_allclose(right, np.interp(GRID.s, [10.0, 20.0], [-2.5, -1.0]))
    # the ego's front and rear reach ℓ/2 along s: a knot is bounded by the road where its body is narrowest
    from scipy.ndimage import maximum_filter1d, minimum_filter1d
    size = 2 * math.ceil(0.5 * EGO.length / GRID.ds) + 1
    np.testing.assert_allclose(result.d_lb, maximum_filter1d(right, size, mode="nearest") + cfg.road_margin
                               + HALF + cfg.ego_margin)
    np.testing.assert_allclose(result.d_ub, minimum_filter1d(left, size, mode="nearest") - cfg.road_margin
                               - HALF - cfg.ego_margin)
    assert result.d_ub[-1] == pytest.approx(2.0 - 0.2 - HALF - cfg.ego_margin)
    assert result.d_ub[0] - result.d_ub[-1] > 2.0  # not the envelope: the road where each knot is


def test_a_road_narrowing_beside_an_obstacle_closes_its_gap():
    from services.decision.config import DecisionConfig
    from services.decision.core import find_gaps

    car = box("car", 30.0, 34.5, -0.9, 0.9)
    wide = scene(car, grid=Grid(s0=0.0, ds=1.0, n=60), road=RoadLimits(right=-5.0, left=5.0))
    narrow_there = scene(car, grid=Grid(s0=0.0, ds=1.0, n=60),
                         road=RoadLimits.along([0.0, 25.0, 28.0], [-5.0, -5.0, -1.0], [5.0, 5.0, 5.0]))
    assert find_gaps(wide, EGO, DecisionConfig())["car"].below.fits
    assert not find_gaps(narrow_there, EGO, DecisionConfig())["car"].below.fits
    assert find_gaps(narrow_there, EGO, DecisionConfig())["car"].above.fits
