"""Decision Governor core: gaps, the decision tree of paper Fig. 3 and the policies."""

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
    Side,
)
from common.scenario import Vehicle
from services.decision.config import DecisionConfig
from services.decision.core import (
    POLICY_CLASSES,
    CostPolicy,
    DecisionPolicy,
    HysteresisPolicy,
    RiskPolicy,
    UnknownPolicyError,
    find_gaps,
    make_policy,
)

EGO = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROAD = RoadLimits(right=-2.5, left=5.25)
CFG = DecisionConfig(gap_margin=0.2, kept_gap_margin=0.1)  # the numbers below are for these margins
NEEDED = EGO.width + CFG.gap_margin  # 2.0 m


def box(
    oid: str, s_min: float, s_max: float, d_min: float, d_max: float, *, dynamic: bool = False
) -> FrenetObstacle:
    """A Frenet box obstacle with its edge points interpolated every ~0.5 m."""
    s = np.linspace(s_min, s_max, max(2, math.ceil((s_max - s_min) / 0.5) + 1))
    d = np.linspace(d_min, d_max, max(2, math.ceil((d_max - d_min) / 0.5) + 1))
    points = np.vstack(
        [
            np.column_stack([s, np.full_like(s, d_min)]),
            np.column_stack([s, np.full_like(s, d_max)]),
            np.column_stack([np.full_like(d, s_min), d]),
            np.column_stack([np.full_like(d, s_max), d]),
        ]
    )
    corners = np.array([[s_min, d_min], [s_max, d_min], [s_max, d_max], [s_min, d_max]])
    return FrenetObstacle(
        id=oid,
        kind=ObstacleKind.VEHICLE,
        members=(oid,),
        s=0.5 * (s_min + s_max),
        d=0.5 * (d_min + d_max),
        heading=0.0,
        speed=3.0 if dynamic else 0.0,
        vs=3.0 if dynamic else 0.0,
        vd=0.0,
        outline=corners,
        points=points,
        footprint=corners,
        dynamic=dynamic,
    )


def car(oid: str, s: float, d: float, *, length: float = 5.0, width: float = 2.0) -> FrenetObstacle:
    return box(oid, s - length / 2, s + length / 2, d - width / 2, d + width / 2)


def scene(*static: FrenetObstacle, dynamic: tuple[FrenetObstacle, ...] = (), road: RoadLimits = ROAD) -> FrenetScene:
    return FrenetScene(
        ego=EgoFrenet(s=0.0, d=0.0, phi=0.0, speed=5.0),
        static=static,
        dynamic=dynamic,
        grid=Grid(s0=0.0, ds=1.0, n=60),
        road=road,
    )


def ids(partition: Partition) -> dict[str, tuple[str, ...]]:
    return {
        "lower": partition.lower,
        "upper": partition.upper,
        "risk": partition.risk,
        "blocked": partition.blocked,
    }


# -- gaps --------------------------------------------------------------------------------
def test_gaps_of_a_lone_obstacle():
    gaps = find_gaps(scene(car("c", 20.0, 0.0)), EGO, CFG)["c"]
    assert gaps.group == ("c",)
    assert (gaps.below.lo, gaps.below.hi) == pytest.approx((-2.5, -1.0))
    assert (gaps.above.lo, gaps.above.hi) == pytest.approx((1.0, 5.25))
    assert gaps.below.width == pytest.approx(1.5)
    assert gaps.above.width == pytest.approx(4.25)
    assert not gaps.below.fits and gaps.above.fits
    assert math.isinf(gaps.below.cost)
    # the reference point needs d ≥ 1.0 + 0.9; nearest to d = 0 is 1.9
    assert gaps.above.d_target == pytest.approx(1.9)
    assert gaps.above.cost == pytest.approx(CFG.w_deviation * 1.9 - CFG.w_width * 4.25)


def test_gap_fits_exactly_at_ego_width_plus_margin():
    road = RoadLimits(right=-1.0 - NEEDED, left=1.0 + NEEDED - 1e-9)
    gaps = find_gaps(scene(car("c", 20.0, 0.0), road=road), EGO, CFG)["c"]
    assert gaps.below.fits
    assert not gaps.above.fits


def test_target_is_zero_when_the_gap_contains_the_reference():
    gaps = find_gaps(scene(car("c", 20.0, 3.0)), EGO, CFG)["c"]  # d ∈ [2, 4]
    assert gaps.below.d_target == 0.0
    assert gaps.below.cost == pytest.approx(-CFG.w_width * 4.5)


def test_obstacle_beyond_the_road_edge_leaves_the_road_as_its_gap():
    gaps = find_gaps(scene(car("off", 20.0, -4.0)), EGO, CFG)["off"]  # d ∈ [-5, -3], road from -2.5
    assert (gaps.above.lo, gaps.above.hi) == pytest.approx((ROAD.right, ROAD.left))
    assert not gaps.below.fits


def test_a_car_parked_beyond_the_kerb_behind_another_leaves_the_road_open():
    # RUS_Bicycle-2: two cars parked side by side right of a 3 m lane, the nearer one reaching 0.2 m onto it with
    # its safety buffer; the outer one's gap above was the strip between the two cars, off the road: it was
    # BLOCKED and closed the corridor, and the ego stopped before them
    road = RoadLimits(right=-1.5, left=1.5)
    outer, inner = car("outer", 20.0, -6.0, width=2.6), car("inner", 20.0, -3.0, width=2.6)  # d ⊂ [-7.3, -1.7]
    gaps = find_gaps(scene(outer, inner, road=road), EGO, CFG)
    assert (gaps["outer"].above.lo, gaps["outer"].above.hi) == pytest.approx((-1.5, 1.5))
    assert (gaps["inner"].above.lo, gaps["inner"].above.hi) == pytest.approx((-1.5, 1.5))
    for name in POLICY_CLASSES:
        part = make_policy(CFG, name).partition(scene(outer, inner, road=road), EGO)
        assert part.lower == ("outer", "inner") and not part.blocked, name


def test_neighbouring_obstacle_narrows_a_gap():
    road = RoadLimits(right=-4.0, left=4.0)
    a = car("a", 20.0, 1.5)  # d ∈ [0.5, 2.5]: 1.5 m above it, too narrow; 4.5 m below
    assert make_policy(CFG).partition(scene(a, road=road), EGO).side_of("a") is Side.UPPER

    b = box("b", 21.0, 30.0, -2.5, -0.8)  # overlaps a in s, lies below it: leaves 1.3 m
    gaps = find_gaps(scene(a, b, road=road), EGO, CFG)
    assert (gaps["a"].below.lo, gaps["a"].below.hi) == pytest.approx((-0.8, 0.5))
    assert (gaps["b"].above.lo, gaps["b"].above.hi) == pytest.approx((-0.8, 0.5))
    assert (gaps["b"].below.lo, gaps["b"].below.hi) == pytest.approx((-4.0, -2.5))
    part = make_policy(CFG).partition(scene(a, b, road=road), EGO)
    assert part.blocked == ("a", "b")

    far = box("b", 23.0, 30.0, -2.5, -0.8)  # no longer beside a
    assert find_gaps(scene(a, far, road=road), EGO, CFG)["a"].below.lo == pytest.approx(-4.0)


def test_nearest_neighbour_on_each_side_bounds_the_gap():
    o = car("o", 20.0, 1.0)  # d ∈ [0, 2]
    below = (box("b1", 18.0, 22.0, -2.5, -2.0), box("b2", 19.0, 21.0, -1.5, -1.0))
    above = (box("a1", 15.0, 19.0, 4.0, 5.0), box("a2", 21.0, 26.0, 3.0, 3.5))
    gaps = find_gaps(scene(o, *below, *above), EGO, CFG)["o"]
    assert (gaps.below.lo, gaps.below.hi) == pytest.approx((-1.0, 0.0))
    assert (gaps.above.lo, gaps.above.hi) == pytest.approx((2.0, 3.0))


def test_overlapping_obstacles_act_as_one():
    a = box("a", 18.0, 23.0, -1.0, 0.5)
    b = box("b", 21.0, 26.0, 0.0, 1.5)  # overlaps a in s and d
    gaps = find_gaps(scene(a, b), EGO, CFG)
    for oid in ("a", "b"):
        assert gaps[oid].group == ("a", "b")
        assert (gaps[oid].below.lo, gaps[oid].below.hi) == pytest.approx((-2.5, -1.0))
        assert (gaps[oid].above.lo, gaps[oid].above.hi) == pytest.approx((1.5, 5.25))
    part = make_policy(CFG).partition(scene(a, b), EGO)
    assert part.lower == ("a", "b")


def test_merging_repeats_until_group_boxes_are_disjoint():
    a = box("a", 10.0, 20.0, 0.0, 1.0)
    b = box("b", 15.0, 30.0, 0.5, 3.0)  # overlaps a
    c = box("c", 11.0, 14.0, 2.0, 2.5)  # overlaps neither a nor b, but the box of {a, b}
    d = box("d", 40.0, 45.0, 0.0, 1.0)  # apart
    gaps = find_gaps(scene(a, b, c, d), EGO, CFG)
    assert gaps["c"].group == ("a", "b", "c")
    assert gaps["a"].group == ("a", "b", "c")
    assert gaps["d"].group == ("d",)
    assert gaps["c"].below.hi == pytest.approx(0.0)
    assert gaps["c"].above.lo == pytest.approx(3.0)


def test_dynamic_obstacles_are_neither_partitioned_nor_neighbours():
    o = car("o", 20.0, 1.5)
    oncoming = box("oncoming", 15.0, 25.0, 3.0, 5.0, dynamic=True)
    sc = scene(o, dynamic=(oncoming,))
    gaps = find_gaps(sc, EGO, CFG)
    assert set(gaps) == {"o"}
    assert gaps["o"].above.hi == pytest.approx(ROAD.left)
    for name in POLICY_CLASSES:
        part = make_policy(CFG, name).partition(sc, EGO)
        assert part.side_of("oncoming") is None


# -- the decision tree -------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(POLICY_CLASSES))
def test_parked_car_on_the_right_goes_to_the_lower_set(name):
    part = make_policy(CFG, name).partition(scene(car("parked", 20.0, -1.5)), EGO)  # d ∈ [-2.5, -0.5]
    assert part.lower == ("parked",)
    assert part.upper == part.risk == part.blocked == ()
    assert part.policy == name


@pytest.mark.parametrize("name", sorted(POLICY_CLASSES))
def test_car_on_the_left_edge_goes_to_the_upper_set(name):
    part = make_policy(CFG, name).partition(scene(car("parked", 20.0, 4.25)), EGO)  # d ∈ [3.25, 5.25]
    assert part.upper == ("parked",)
    assert part.lower == part.risk == part.blocked == ()


@pytest.mark.parametrize("name", sorted(POLICY_CLASSES))
def test_no_gap_fits_blocks_the_obstacle(name):
    narrow = RoadLimits(right=-2.0, left=2.0)
    part = make_policy(CFG, name).partition(scene(car("wide", 20.0, 0.0), road=narrow), EGO)
    assert part.blocked == ("wide",)
    assert part.lower == part.upper == part.risk == ()


def test_risk_policy_leaves_a_centred_obstacle_to_the_optimizer():
    wide = RoadLimits(right=-5.0, left=5.0)
    sc = scene(car("centre", 20.0, 0.0), car("parked", 40.0, -4.0), road=wide)
    part = make_policy(CFG, "risk").partition(sc, EGO)
    assert part.risk == ("centre",)
    assert part.lower == ("parked",)  # only one gap fits: the tree decides, not the policy


@pytest.mark.parametrize(("d", "side"), [(-0.3, Side.LOWER), (0.3, Side.UPPER)])
def test_cost_policy_picks_the_cheaper_gap(d, side):
    wide = RoadLimits(right=-5.0, left=5.0)
    sc = scene(car("o", 20.0, d), road=wide)
    gaps = find_gaps(sc, EGO, CFG)["o"]
    assert gaps.above.fits and gaps.below.fits
    # d = -0.3: above [0.7, 5] → 1.6 − 0.2·4.3 = 0.74; below [-5, -1.3] → 2.2 − 0.2·3.7 = 1.46
    cheap, dear = (gaps.above, gaps.below) if side is Side.LOWER else (gaps.below, gaps.above)
    assert cheap.cost == pytest.approx(0.74)
    assert dear.cost == pytest.approx(1.46)
    assert make_policy(CFG, "cost").partition(sc, EGO).side_of("o") is side


def test_gap_width_weight_can_outweigh_deviation():
    road = RoadLimits(right=-3.0, left=9.0)
    sc = scene(box("o", 18.0, 22.0, -1.0, 1.4), road=road)
    # above [1.4, 9]: |d| 2.3, width 7.6; below [-3, -1]: |d| 1.9, width 2.0
    assert make_policy(CFG).partition(sc, EGO).side_of("o") is Side.LOWER
    no_width = CFG.model_copy(update={"w_width": 0.0})
    assert make_policy(no_width).partition(sc, EGO).side_of("o") is Side.UPPER


@pytest.mark.parametrize(("tie_break", "side"), [("left", Side.LOWER), ("right", Side.UPPER)])
def test_equal_costs_go_to_the_tie_break_side(tie_break, side):
    sc = scene(car("o", 20.0, 0.0), road=RoadLimits(right=-5.0, left=5.0))
    cfg = DecisionConfig(tie_break=tie_break)
    assert make_policy(cfg).partition(sc, EGO).side_of("o") is side


# -- hysteresis --------------------------------------------------------------------------
WIDE = RoadLimits(right=-5.0, left=5.0)
NOISE = [0.05, -0.04, 0.06, -0.08, 0.02, -0.05, 0.07, -0.01]


def test_hysteresis_keeps_its_side_under_noise_that_flips_cost():
    cost, hyst = make_policy(CFG, "cost"), make_policy(CFG, "hysteresis")
    cost_sides, hyst_sides = [], []
    for d in NOISE:
        sc = scene(car("o", 20.0, d), road=WIDE)
        cost_sides.append(cost.partition(sc, EGO).side_of("o"))
        hyst_sides.append(hyst.partition(sc, EGO).side_of("o"))
    assert set(cost_sides) == {Side.LOWER, Side.UPPER}
    assert hyst_sides == [Side.UPPER] * len(NOISE)  # first reading: obstacle left of centre


def test_hysteresis_without_margin_follows_cost():
    cfg = CFG.model_copy(update={"hysteresis_margin": 0.0})
    cost, hyst = make_policy(cfg, "cost"), make_policy(cfg, "hysteresis")
    for d in NOISE:
        sc = scene(car("o", 20.0, d), road=WIDE)
        assert hyst.partition(sc, EGO).side_of("o") is cost.partition(sc, EGO).side_of("o")


def test_hysteresis_switches_when_the_other_side_is_much_cheaper():
    hyst = make_policy(CFG, "hysteresis")
    assert hyst.partition(scene(car("o", 20.0, 0.05), road=WIDE), EGO).side_of("o") is Side.UPPER
    # above now slightly cheaper (0.98 vs 1.22, gain 0.24 < 0.5): keep
    assert hyst.partition(scene(car("o", 20.0, -0.1), road=WIDE), EGO).side_of("o") is Side.UPPER
    # above now costs 0.9 − 1.0, below 2.9 − 0.6: gain 2.4 > 0.5
    assert hyst.partition(scene(car("o", 20.0, -1.0), road=WIDE), EGO).side_of("o") is Side.LOWER


def test_hysteresis_switches_when_its_side_no_longer_fits():
    hyst = make_policy(CFG, "hysteresis")
    assert hyst.partition(scene(car("o", 20.0, 0.05), road=WIDE), EGO).side_of("o") is Side.UPPER
    assert hyst.partition(scene(car("o", 20.0, -3.5), road=WIDE), EGO).side_of("o") is Side.LOWER


def test_hysteresis_forgets_obstacles_no_longer_seen():
    hyst = make_policy(CFG, "hysteresis")
    assert hyst.partition(scene(car("o", 20.0, 0.05), road=WIDE), EGO).side_of("o") is Side.UPPER
    for _ in range(CFG.hysteresis_memory + 1):  # missing for longer than a perception flicker
        hyst.partition(scene(car("other", 20.0, 0.05), road=WIDE), EGO)
    assert hyst.partition(scene(car("o", 20.0, -0.05), road=WIDE), EGO).side_of("o") is Side.LOWER


def test_hysteresis_keeps_the_side_of_an_obstacle_missing_for_a_few_frames():
    hyst = make_policy(CFG, "hysteresis")
    assert hyst.partition(scene(car("o", 20.0, 0.05), road=WIDE), EGO).side_of("o") is Side.UPPER
    for _ in range(CFG.hysteresis_memory):
        hyst.partition(scene(car("other", 20.0, 0.05), road=WIDE), EGO)
    assert hyst.partition(scene(car("o", 20.0, -0.05), road=WIDE), EGO).side_of("o") is Side.UPPER


def test_hysteresis_remembers_through_a_blocked_cycle_and_resets():
    hyst = make_policy(CFG, "hysteresis")
    assert isinstance(hyst, HysteresisPolicy)
    hyst.partition(scene(car("o", 20.0, 0.05), road=WIDE), EGO)
    narrow = RoadLimits(right=-2.0, left=2.0)
    assert hyst.partition(scene(car("o", 20.0, 0.0), road=narrow), EGO).side_of("o") is Side.BLOCKED
    assert hyst.partition(scene(car("o", 20.0, -0.05), road=WIDE), EGO).side_of("o") is Side.UPPER
    hyst.reset()
    assert hyst.partition(scene(car("o", 20.0, -0.05), road=WIDE), EGO).side_of("o") is Side.LOWER


# -- registry ----------------------------------------------------------------------------
def test_make_policy_by_name_and_default():
    assert set(POLICY_CLASSES) == {"cost", "risk", "hysteresis"}
    assert isinstance(make_policy(CFG), CostPolicy)
    assert isinstance(make_policy(DecisionConfig(policy="risk")), RiskPolicy)
    policy: DecisionPolicy = make_policy(CFG, "hysteresis")
    assert policy.name == "hysteresis"
    assert make_policy(CFG, "hysteresis") is not policy  # fresh memory each time


def test_make_policy_unknown_name_lists_known_names():
    with pytest.raises(UnknownPolicyError) as err:
        make_policy(CFG, "coinflip")
    assert isinstance(err.value, ValueError)
    message = str(err.value)
    assert "coinflip" in message
    for name in POLICY_CLASSES:
        assert name in message


def test_empty_scene_gives_an_empty_partition():
    for name in POLICY_CLASSES:
        part = make_policy(CFG, name).partition(scene(), EGO)
        assert part == Partition(lower=(), upper=(), risk=(), blocked=(), policy=name)


def test_config_is_frozen_strict_and_scales():
    with pytest.raises(ValidationError):
        DecisionConfig(policy="coinflip")
    with pytest.raises(ValidationError):
        DecisionConfig(gap=0.3)
    with pytest.raises(ValidationError):
        CFG.gap_margin = 1.0
    small = CFG.scaled(0.1)
    assert small.gap_margin == pytest.approx(0.1 * CFG.gap_margin)
    assert small.hysteresis_margin == pytest.approx(0.1 * CFG.hysteresis_margin)
    assert (small.w_deviation, small.w_width, small.policy) == (CFG.w_deviation, CFG.w_width, CFG.policy)


def test_scaled_config_gives_the_same_decisions_on_a_scaled_scene():
    big = scene(car("a", 20.0, -0.3), car("b", 40.0, -1.5), car("c", 60.0, 0.0), road=WIDE)
    k = 0.1
    small_ego = Vehicle(length=0.45, width=0.18, lf=0.11, lr=0.17, max_steer=0.6)
    small = scene(
        car("a", 2.0, -0.03, length=0.5, width=0.2),
        car("b", 4.0, -0.15, length=0.5, width=0.2),
        car("c", 6.0, 0.0, length=0.5, width=0.2),
        road=RoadLimits(right=WIDE.right * k, left=WIDE.left * k),
    )
    for name in POLICY_CLASSES:
        assert ids(make_policy(CFG, name).partition(big, EGO)) == ids(
            make_policy(CFG.scaled(k), name).partition(small, small_ego)
        )


# -- properties against a brute-force reference -------------------------------------------
def reference_gaps(boxes: dict[str, tuple[float, float, float, float]], road: RoadLimits):
    """Merge overlapping boxes pair by pair until none overlap, then scan the neighbours."""

    def overlap(p, q) -> bool:
        return p[0] <= q[1] and q[0] <= p[1] and p[2] <= q[3] and q[2] <= p[3]

    groups = [({oid}, b) for oid, b in boxes.items()]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                (mi, p), (mj, q) = groups[i], groups[j]
                if overlap(p, q):
                    box_ = (min(p[0], q[0]), max(p[1], q[1]), min(p[2], q[2]), max(p[3], q[3]))
                    groups[i] = (mi | mj, box_)
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    out = {}
    for members, (s0, s1, d0, d1) in groups:
        lo, hi = road.right, road.left
        for _, (t0, t1, e0, e1) in groups:
            if t0 <= s1 and s0 <= t1 and e1 > road.right and e0 < road.left:  # a neighbour on the road
                if e1 < d0:
                    lo = max(lo, e1)
                elif e0 > d1:
                    hi = min(hi, e0)
        for oid in members:
            out[oid] = (members, (lo, min(d0, road.left)), (max(d1, road.right), hi))
    return out


boxes_strategy = st.lists(
    st.tuples(st.floats(0.0, 50.0), st.floats(0.5, 12.0), st.floats(-4.0, 6.0), st.floats(0.2, 3.0)),
    max_size=12,
)


@settings(max_examples=100, deadline=None)
@given(specs=boxes_strategy)
def test_gaps_match_brute_force_reference(specs):
    obstacles = [box(f"o{i}", s, s + ls, d, d + wd) for i, (s, ls, d, wd) in enumerate(specs)]
    boxes = {o.id: (o.s_min, o.s_max, o.d_min, o.d_max) for o in obstacles}
    want = reference_gaps(boxes, ROAD)
    got = find_gaps(scene(*obstacles), EGO, CFG)
    assert set(got) == set(want)
    for oid, (members, below, above) in want.items():
        assert set(got[oid].group) == members
        assert (got[oid].below.lo, got[oid].below.hi) == pytest.approx(below)
        assert (got[oid].above.lo, got[oid].above.hi) == pytest.approx(above)
        assert got[oid].below.fits == (below[1] - below[0] >= NEEDED)
        assert got[oid].above.fits == (above[1] - above[0] >= NEEDED)


@settings(max_examples=60, deadline=None)
@given(specs=boxes_strategy)
def test_partition_is_consistent_with_the_tree(specs):
    obstacles = [box(f"o{i}", s, s + ls, d, d + wd) for i, (s, ls, d, wd) in enumerate(specs)]
    sc = scene(*obstacles)
    gaps = find_gaps(sc, EGO, CFG)
    for name in POLICY_CLASSES:
        part = make_policy(CFG, name).partition(sc, EGO)
        listed = part.lower + part.upper + part.risk + part.blocked
        assert sorted(listed) == sorted(o.id for o in obstacles)  # disjoint and complete
        for oid, g in gaps.items():
            side = part.side_of(oid)
            assert side is not None
            assert {part.side_of(m) for m in g.group} == {side}
            if side is Side.LOWER:
                assert g.above.fits
            elif side is Side.UPPER:
                assert g.below.fits
            elif side is Side.RISK:
                assert name == "risk" and g.above.fits and g.below.fits
            else:
                assert not g.above.fits and not g.below.fits
