"""The governor across cycles (services/decision/cycle.py): association, kept sides, the switch rule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.model import Corridor, EgoFrenet, FrenetObstacle, FrenetScene, Grid, ObstacleKind, RoadLimits, Side
from common.scenario import Vehicle
from services.decision.config import DecisionConfig
from services.decision.core import find_gaps, make_policy
from services.decision.cycle import SideKeeper, drivable

EGO = Vehicle(length=4.5, width=1.8, lf=1.1, lr=1.7, max_steer=0.6)
ROAD = RoadLimits(right=-2.5, left=5.25)
CFG = DecisionConfig(gap_margin=0.2, kept_gap_margin=0.1, switch_confirm_time=0.0)  # the numbers below are for
# these margins; changes are made in the frame they are proposed (the debounce has tests of its own, at the end)


def box(oid: str, s_min: float, s_max: float, d_min: float, d_max: float) -> FrenetObstacle:
    """A static Frenet box obstacle, edge points every ~0.5 m."""
    s = np.linspace(s_min, s_max, 12)
    d = np.linspace(d_min, d_max, 6)
    points = np.vstack([np.c_[s, np.full_like(s, d_min)], np.c_[s, np.full_like(s, d_max)],
                        np.c_[np.full_like(d, s_min), d], np.c_[np.full_like(d, s_max), d]])
    corners = np.array([[s_min, d_min], [s_max, d_min], [s_max, d_max], [s_min, d_max]])
    return FrenetObstacle(id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=0.5 * (s_min + s_max),
                          d=0.5 * (d_min + d_max), heading=0.0, speed=0.0, vs=0.0, vd=0.0, outline=corners,
                          points=points, footprint=corners, dynamic=False)


def car(oid: str, s: float, d_min: float, d_max: float, length: float = 6.0) -> FrenetObstacle:
    return box(oid, s - length / 2, s + length / 2, d_min, d_max)


def scene(*static: FrenetObstacle, ego_s: float = 0.0, ego_d: float = 0.0, phi: float = 0.0,
          speed: float = 6.0) -> FrenetScene:
    return FrenetScene(ego=EgoFrenet(s=ego_s, d=ego_d, phi=phi, speed=speed), static=static, dynamic=(),
                       grid=Grid(s0=ego_s, ds=1.0, n=80), road=ROAD)


def keeper(policy: str, config: DecisionConfig = CFG) -> SideKeeper:
    return SideKeeper(make_policy(config, policy), config, EGO)


def side(partition, oid: str = "o") -> Side | None:
    return partition.side_of(oid)


# A 1 m wide obstacle at d ∈ [-0.27, 0.73] leaves two fitting gaps of equal cost (0.72): ±0.15 m of
# noise makes either one cheaper by 0.36, less than the switch margin (0.5).
def flickering_frames(n: int = 30) -> list[FrenetScene]:
    rng = np.random.default_rng(7)
    frames = []
    for k in range(n):
        shift = 0.15 * (-1) ** k + rng.uniform(-0.02, 0.02)
        frames.append(scene(car("o", 40.0, -0.27 + shift, 0.73 + shift), ego_s=0.5 * k))
    return frames


# -- a flickering obstacle -----------------------------------------------------------------
@pytest.mark.parametrize("policy", ["cost", "hysteresis"])
def test_a_flickering_obstacle_keeps_its_first_side(policy):
    frames = flickering_frames()
    raw = make_policy(CFG.model_copy(update={"hysteresis_margin": 0.0}), "cost")
    assert len({side(raw.partition(f, EGO)) for f in frames}) == 2  # the noise does flip the cheaper gap
    gov = keeper(policy)
    sides = [side(gov.partition(f, now=0.1 * k)) for k, f in enumerate(frames)]
    assert sides[0] in (Side.LOWER, Side.UPPER)
    assert set(sides) == {sides[0]}


def test_a_flickering_obstacle_stays_a_risk_while_both_sides_are_drivable():
    gov = keeper("risk")
    sides = [side(gov.partition(f, now=0.1 * k)) for k, f in enumerate(flickering_frames())]
    assert set(sides) == {Side.RISK}


def test_a_risk_obstacle_gets_the_one_side_still_drivable():
    # ego 12 m before the car, already in the gap above: going below would take > 3 m sideways
    frame = scene(car("o", 30.0, -0.4, 2.0), ego_s=12.0, ego_d=3.3)
    assert side(make_policy(CFG, "risk").partition(frame, EGO)) is Side.RISK
    assert side(keeper("risk").partition(frame, now=0.0)) is Side.LOWER


# -- switches ------------------------------------------------------------------------------
def _held_lower_then(frame: FrenetScene, policy: str = "cost") -> Side | None:
    """The side of `frame` after a first frame in which only the gap above the car fits (held: LOWER)."""
    gov = keeper(policy)
    first = scene(car("o", 50.0, -1.0, 3.0))  # below 1.5 m: only the gap above (2.25 m) fits
    assert side(gov.partition(first, now=0.0)) is Side.LOWER
    return side(gov.partition(frame, now=0.1))


@pytest.mark.parametrize("policy", ["cost", "risk", "hysteresis"])
def test_a_switch_that_is_still_drivable_is_made(policy):
    # far from the car, the gap below becomes wide and cheap, the one above just fits with the kept margin
    frame = scene(car("o", 50.0, 1.2, 3.3), ego_s=1.0)
    assert _held_lower_then(frame, policy) is Side.UPPER


@pytest.mark.parametrize("policy", ["cost", "risk", "hysteresis"])
def test_a_late_switch_is_refused(policy):
    # the same change of view 8 m before the car at 6 m/s: the ego (d = 4.3) cannot get below in time
    frame = scene(car("o", 50.0, 1.2, 3.3), ego_s=39.0, ego_d=4.3)
    gaps = find_gaps(frame, EGO, CFG, held={"o": Side.LOWER})["o"]
    assert not drivable(gaps.below, gaps.s_min, frame.ego, EGO, CFG)
    assert _held_lower_then(frame, policy) is Side.LOWER


@pytest.mark.parametrize("policy", ["cost", "risk", "hysteresis"])
def test_a_held_side_that_no_longer_fits_and_no_drivable_other_is_blocked(policy):
    # above: 1.65 m, below: 3.0 m but late; at 3 m/s the ego stops in 2.25 m of the 5.75 m left
    frame = scene(car("o", 50.0, 0.5, 3.6), ego_s=39.0, ego_d=4.3, speed=3.0)
    assert _held_lower_then(frame, policy) is Side.BLOCKED


@pytest.mark.parametrize("policy", ["cost", "risk", "hysteresis"])
def test_a_held_side_that_closes_too_late_to_stop_is_kept(policy):
    # the same view at 6 m/s: stopping needs 9 m at stop_decel, 5.75 m are left — braking would end
    # alongside the car, so the side is kept (the tracker's conflict check watches the true footprint)
    frame = scene(car("o", 50.0, 0.5, 3.6), ego_s=39.0, ego_d=4.3, speed=6.0)
    assert _held_lower_then(frame, policy) is Side.LOWER


def test_a_first_decision_too_late_takes_the_other_side_or_blocks():
    # the cheaper gap (below, d_target nearer 0) is out of reach from d = 3.4 eight metres before the car
    frame = scene(car("o", 40.0, -0.3, 1.5), ego_s=29.0, ego_d=3.4)
    assert side(make_policy(CFG, "cost").partition(frame, EGO)) is Side.UPPER
    assert side(keeper("cost").partition(frame, now=0.0)) is Side.LOWER
    narrow = scene(car("o", 40.0, -0.3, 3.3), ego_s=29.0, ego_d=4.3)  # above 1.95 m: does not fit fresh
    assert side(keeper("cost").partition(narrow, now=0.0)) is Side.BLOCKED


# -- fits with hysteresis ------------------------------------------------------------------
def test_a_kept_side_stays_on_a_marginal_gap():
    # gap above 1.95 m: under ego width + gap_margin (2.0 m), above ego width + kept_gap_margin (1.9 m)
    marginal = scene(car("o", 50.0, -1.0, 3.3), ego_s=5.0)
    assert side(make_policy(CFG, "cost").partition(marginal, EGO)) is Side.BLOCKED
    assert side(keeper("cost").partition(marginal, now=0.0)) is Side.BLOCKED  # a first decision: no fit
    assert _held_lower_then(marginal) is Side.LOWER


def test_marginal_noise_does_not_flip_fits_and_blocked():
    gov, raw = keeper("cost"), make_policy(CFG, "cost")
    rng = np.random.default_rng(3)
    sides, raw_sides = [], []
    for k in range(40):
        top = 3.28 + rng.normal(0.0, 0.02)  # the gap above is 1.97 ± 0.02 m: fits fully one frame in seven
        frame = scene(car("o", 60.0, -1.0, top), ego_s=0.3 * k)
        sides.append(side(gov.partition(frame, now=0.1 * k)))
        raw_sides.append(side(raw.partition(frame, EGO)))
    assert {Side.LOWER, Side.BLOCKED} <= set(raw_sides)  # alone, the tree flips between fitting and blocked
    first = next(k for k, s in enumerate(sides) if s is Side.LOWER)
    assert set(sides[first:]) == {Side.LOWER}


# -- association ---------------------------------------------------------------------------
def test_a_new_id_near_a_vanished_one_keeps_its_side():
    gov = keeper("cost")
    assert side(gov.partition(scene(car("a", 50.0, -1.0, 3.0)), now=0.0), "a") is Side.LOWER
    # the same car under a new id, 0.3 m off, its gap above now marginal (fits only as a kept side)
    frame = scene(car("b", 50.3, -1.0, 3.3), ego_s=1.0)
    assert side(keeper("cost").partition(frame, now=0.1), "b") is Side.BLOCKED
    out = gov.partition(frame, now=0.1)
    assert side(out, "b") is Side.LOWER
    assert "a" not in gov.memory and gov.memory["b"].side is Side.LOWER


def test_a_far_new_id_is_a_new_obstacle_and_old_memories_are_forgotten():
    gov = keeper("cost")
    gov.partition(scene(car("a", 50.0, -1.0, 3.0)), now=0.0)
    gov.partition(scene(car("b", 80.0, 0.9, 3.25)), now=0.1)
    assert gov.memory["a"].side is Side.LOWER and gov.memory["b"].side is Side.UPPER
    gov.partition(scene(car("b", 80.0, 0.9, 3.25)), now=0.1 + CFG.forget_after + 0.1)
    assert set(gov.memory) == {"b"}


def test_overlapping_obstacles_share_one_decision():
    gov = keeper("cost")
    out = gov.partition(scene(car("a", 50.0, -1.0, 1.0), car("b", 52.0, 0.8, 3.0)), now=0.0)
    assert side(out, "a") is side(out, "b") is Side.LOWER


def test_swapping_the_policy_keeps_the_sides_taken():
    gov = keeper("cost")
    gov.partition(scene(car("o", 50.0, -1.0, 3.0)), now=0.0)
    gov.policy = make_policy(CFG, "risk")
    marginal = scene(car("o", 50.0, -1.0, 3.3), ego_s=1.0)  # a fresh governor would block
    assert side(keeper("risk").partition(marginal, now=0.1)) is Side.BLOCKED
    out = gov.partition(marginal, now=0.1)
    assert out.policy == "risk" and side(out) is Side.LOWER


def test_a_blocked_obstacle_reopens_only_with_the_full_margin():
    gov = keeper("cost")
    gov.partition(scene(car("o", 60.0, -1.0, 3.0)), now=0.0)  # held: LOWER
    tops = [3.4, 3.3, 3.3, 3.2]  # gap above 1.85 (blocked), 1.95 twice (kept-fit only), 2.05 (fits fully)
    sides = [side(gov.partition(scene(car("o", 60.0, -1.0, top), ego_s=1.0 + k), now=0.1 * (k + 1)))
             for k, top in enumerate(tops)]
    assert sides == [Side.BLOCKED, Side.BLOCKED, Side.BLOCKED, Side.LOWER]


def test_a_blocked_obstacle_does_not_reopen_on_a_side_the_stopped_ego_cannot_reach():
    gov = keeper("cost")
    gov.partition(scene(car("o", 60.0, -1.0, 3.0)), now=0.0)  # held: LOWER (the gap above)
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.4), ego_s=40.0), now=0.1)) is Side.BLOCKED
    # the ego stopped 5 m before the car at d = -0.5; the gap above fits fully again, but reaching d >= 4.1
    # in the 2.75 m left before the car's rear is beyond any steering: it stays BLOCKED
    stopped = {"ego_s": 52.0, "ego_d": -0.5, "speed": 0.0}
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.2), **stopped), now=0.2)) is Side.BLOCKED
    # from far back the same gap is reached: it reopens on the held side
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.2), ego_s=5.0), now=0.3)) is Side.LOWER


# -- a change of the held side is debounced ------------------------------------------------------
DEBOUNCED = CFG.model_copy(update={"switch_confirm_time": 0.3})


def test_one_frame_of_a_closing_held_gap_far_away_changes_nothing():
    gov = keeper("cost", DEBOUNCED)
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.0)), now=0.0)) is Side.LOWER  # the gap above: 2.25 m
    # one frame with the gap above at 1.85 m (below the kept margin), 55 m before the car, then it is back
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.4), ego_s=0.5), now=0.1)) is Side.LOWER
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.0), ego_s=1.0), now=0.2)) is Side.LOWER
    # the same reading again later starts a new wait: still held
    assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.4), ego_s=1.5), now=0.3)) is Side.LOWER


def test_a_change_that_persists_is_made_after_the_confirm_time():
    gov = keeper("cost", DEBOUNCED)
    gov.partition(scene(car("o", 60.0, -1.0, 3.0)), now=0.0)  # held: LOWER
    closed = [side(gov.partition(scene(car("o", 60.0, -1.0, 3.4), ego_s=0.5 * k), now=0.1 * k)) for k in range(1, 6)]
    assert closed == [Side.LOWER, Side.LOWER, Side.LOWER, Side.BLOCKED, Side.BLOCKED]  # 0.1 s proposed, 0.4 s made


def test_near_the_obstacle_a_change_is_made_at_once():
    # held LOWER (only the gap above fits), then the gap below opens wide and cheap: a switch to UPPER
    wide_below = car("o", 60.0, 1.2, 3.3)
    far, near = keeper("cost", DEBOUNCED), keeper("cost", DEBOUNCED)
    for gov in (far, near):
        assert side(gov.partition(scene(car("o", 60.0, -1.0, 3.0)), now=0.0)) is Side.LOWER
    # 52 m before the car the switch waits for its confirmation
    assert side(far.partition(scene(wide_below, ego_s=5.0), now=0.1)) is Side.LOWER
    # 8 m before the car's rear at 6 m/s (a stop takes 9 m, the wait 1.8 m more) it is made in the same frame
    assert side(near.partition(scene(wide_below, ego_s=60.0 - 3.0 - 2.25 - 8.0), now=0.1)) is Side.UPPER


# -- a governor that starts mid-drive (adopt) ----------------------------------------------------------
def corridor_over(d_lb: float, d_ub: float, blocked_from: float | None = None) -> Corridor:
    s = np.arange(0.0, 40.0, 1.0)
    return Corridor(s=s, d_lb=np.full_like(s, d_lb), d_ub=np.full_like(s, d_ub),
                    blocked=np.zeros(s.shape, bool) if blocked_from is None else s >= blocked_from)


# The ego stands 1.75 m short of a parked car (its front at s 5.25, the car from s 7), 0.5 m below the gap above
# it: from a standstill that close neither gap can be reached before the car (the S-manoeuvre bound).
STUCK = scene(car("o", 10.0, -1.0, 1.2), ego_s=3.0, ego_d=1.6, speed=0.0)


def test_a_fresh_governor_beside_a_parked_car_blocks_it_for_good():
    gov = keeper("cost")
    assert [side(gov.partition(STUCK, now=0.1 * k)) for k in range(5)] == [Side.BLOCKED] * 5


def test_a_governor_started_mid_pass_holds_the_side_of_the_corridor_it_finds():
    gov = keeper("cost")
    assert gov.adopt(STUCK, corridor_over(2.1, 5.0), now=0.0) == {"o": Side.LOWER}  # the corridor passes above it
    assert [side(gov.partition(STUCK, now=0.1 * k)) for k in range(5)] == [Side.LOWER] * 5
    below = keeper("cost")
    assert below.adopt(STUCK, corridor_over(-2.4, -1.1), now=0.0) == {"o": Side.UPPER}


@pytest.mark.parametrize("corridor", [corridor_over(-2.4, 5.0), corridor_over(2.1, 5.0, blocked_from=0.0)],
                         ids=["overlapping", "blocked"])
def test_a_corridor_that_says_no_side_is_not_adopted(corridor):
    assert keeper("cost").adopt(STUCK, corridor, now=0.0) == {}


def test_a_corridor_bounds_closed_gives_the_sides_of_the_partition_it_held_last():
    """Closed for want of a governor: every knot blocked, the bounds still the last partition's."""
    closed = corridor_over(2.1, 5.0, blocked_from=0.0)
    assert keeper("cost").adopt(STUCK, closed, now=0.0) == {}  # read as open, it says nothing
    gov = keeper("cost")
    assert gov.adopt(STUCK, closed, now=0.0, closed=True) == {"o": Side.LOWER}
    assert side(gov.partition(STUCK, now=0.1)) is Side.LOWER
    # knots without room (d_lb > d_ub) say nothing, closed or not
    no_room = corridor_over(2.1, 1.0, blocked_from=0.0)
    assert keeper("cost").adopt(STUCK, no_room, now=0.0, closed=True) == {}


def test_a_side_already_held_is_not_replaced_by_another_governors_corridor():
    gov = keeper("cost")
    gov.adopt(STUCK, corridor_over(-2.4, -1.1), now=0.0)
    assert gov.adopt(STUCK, corridor_over(2.1, 5.0), now=0.1) == {}
    assert side(gov.partition(STUCK, now=0.2)) is not Side.LOWER


# -- a first decision that cannot stop short in comfort ------------------------------------------
def _follower(d: float, s: float = -15.0) -> FrenetObstacle:
    """A car 4.5 m long coming up behind at 10 m/s, its centre at (s, d)."""
    return replace(box("f", s - 2.25, s + 2.25, d - 0.9, d + 0.9), dynamic=True, speed=10.0, vs=10.0)


def test_a_swerve_no_harsher_than_the_stop_it_replaces_is_taken():
    # at 12 m/s, 20 m from a car whose free side (above it: LOWER) needs 2.4 m to the left: the comfort
    # S-manoeuvre (3 m/s²) reaches 2.08 m, but the stop short would take 3.6 m/s², and at 3.6 m/s² the swerve reaches 2.5 m: it is made
    frame = scene(box("o", 22.25, 28.25, -2.5, 1.5), speed=12.0)
    assert not drivable(find_gaps(frame, EGO, CFG)["o"].above, 22.25, frame.ego, EGO, CFG)
    assert side(keeper("cost").partition(frame, now=0.0)) is Side.LOWER
    # 2.9 m to go: out of the stop's reach (room/8 = 2.5 m at any speed), the ego stops short
    narrow = scene(box("o", 22.25, 28.25, -2.5, 2.0), speed=12.0)
    assert side(keeper("cost").partition(narrow, now=0.0)) is Side.BLOCKED
    # where a comfortable stop (stop_decel: 16 m from 8 m/s, 17 m left) is still possible it is made
    slow = scene(box("o", 19.25, 25.25, -2.5, 2.0), speed=8.0, ego_d=-1.6)
    assert side(keeper("cost").partition(slow, now=0.0)) is Side.BLOCKED


def test_with_a_car_following_in_its_lane_the_ego_swerves_at_the_evasive_limit_rather_than_stop_in_front_of_it():
    parked = box("o", 22.25, 28.25, -2.5, 2.0)  # 2.9 m to the free side: a stop short without a follower
    alone = scene(parked, speed=12.0)
    followed = replace(alone, dynamic=(_follower(d=0.0),))
    beside = replace(alone, dynamic=(_follower(d=-3.5),))  # behind, in no lane of the ego's
    assert side(keeper("cost").partition(alone, now=0.0)) is Side.BLOCKED
    assert side(keeper("cost").partition(followed, now=0.0)) is Side.LOWER  # 6 m/s² reach 4.2 m
    assert side(keeper("cost").partition(beside, now=0.0)) is Side.BLOCKED
    # a comfortable stop is no longer made in front of it either, where the swerve is drivable (4.5 m to go at
    # 8 m/s, 17 m from the car: 3.4 m in comfort, 6.8 m at 6 m/s²)
    slow = scene(box("o", 19.25, 25.25, -2.5, 2.0), speed=8.0, ego_d=-1.6)
    assert side(keeper("cost").partition(slow, now=0.0)) is Side.BLOCKED
    slow = replace(slow, dynamic=(_follower(d=-1.6),))
    assert side(keeper("cost").partition(slow, now=0.0)) is Side.LOWER
