"""Decision Governor (DG): on which side of each static obstacle the ego passes.

Pure: numpy in, a `Partition` out. Paper Sec. III-B, decision tree of Fig. 3: for every static
obstacle O the free lateral gaps below and above it are measured; if only one fits the ego,
the ego takes it; if none fits, O is blocked; if both fit, the policy decides.

Naming: when the ego passes through the gap ABOVE O (larger d, O on its right), O bounds the
corridor from below, O ∈ 𝒪^lb (`Partition.lower`); through the gap BELOW O, O ∈ 𝒪^ub
(`Partition.upper`).

Overlapping obstacles: static obstacles whose [s_min, s_max] × [d_min, d_max] boxes overlap
(touching included) act as one. They are merged into groups until no two group boxes overlap
(the box of a merged group may reach a third obstacle), every member of a group gets the
group's gaps and decision, so two overlapping obstacles are never put on opposite sides. After
merging, every other group that overlaps a group in s lies entirely below or entirely above it.
Dynamic obstacles are not partitioned and do not narrow gaps (the optimizer treats them as risk);
static obstacles without edge points are left out of the partition. A neighbour entirely off the road beside
an obstacle narrows none of its gaps (two cars parked beyond the kerb, one further out: the road is the gap of
either).

Sides held across cycles (services/decision/cycle.py) enter as `held`: the gap on a held side
fits with the smaller `kept_gap_margin`, so noise on a marginal gap does not flip fits/blocked.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from common.model import Array, FrenetObstacle, FrenetScene, Partition, Side
from common.scenario import Vehicle
from services.decision.config import DecisionConfig


class UnknownPolicyError(ValueError):
    """A decision policy name that is not registered."""


# -- gaps --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gap:
    """A free lateral interval [lo, hi] beside an obstacle [m].

    `d_target` is the point of the ego reference point's feasible interval [lo + w/2, hi − w/2]
    nearest to d = 0 (NaN when the ego does not fit at all); `cost` = w_deviation·|d_target|
    − w_width·width, +inf when the gap does not fit (width < ego width + gap_margin).
    """

    lo: float
    hi: float
    width: float
    fits: bool
    d_target: float
    cost: float


@dataclass(frozen=True)
class Gaps:
    """The two gaps of one static obstacle (shared by every member of its overlap group).

    `below`: the paper's lower gap, between the road's right edge or the nearest obstacle below
    and O.d_min — taking it puts O in `Partition.upper`. `above`: the upper gap, between O.d_max
    and the road's left edge or the nearest obstacle above — taking it puts O in `Partition.lower`.
    """

    obstacle_id: str
    group: tuple[str, ...]  # ids acting as one with this obstacle, itself included
    below: Gap
    above: Gap
    s_min: float  # where the group's box starts along s [m]

    @property
    def cheaper(self) -> Side | None:
        """Side O gets if the ego takes the cheaper gap; None when both cost the same."""
        if self.above.cost < self.below.cost:
            return Side.LOWER
        if self.below.cost < self.above.cost:
            return Side.UPPER
        return None


def find_gaps(scene: FrenetScene, ego: Vehicle, config: DecisionConfig,
              held: Mapping[str, Side] | None = None) -> dict[str, Gaps]:
    """Gaps of every static obstacle with edge points, keyed by obstacle id, in scene order.

    `held`: sides kept from earlier cycles (LOWER/UPPER); the gap on a group's held side fits
    with `kept_gap_margin` when its members that hold a side agree. O(n²) in the number of
    static obstacles, vectorised over obstacle pairs.
    """
    obstacles = [o for o in scene.static if o.points.shape[0] > 0]
    if not obstacles:
        return {}
    group_box, group_of = _merge_overlapping(_boxes(obstacles))
    road = scene.road

    # rows: the obstacle whose gaps are measured; columns: its possible neighbours. After merging,
    # an obstacle overlapping another's group in s lies strictly below or above it (or in it).
    s_lo, s_hi, d_lo, d_hi = group_box.T
    # the road's tightest limits beside each group (a road narrowing along s narrows its gaps)
    edges = np.array([road.narrowest(lo, hi) for lo, hi in zip(s_lo, s_hi)]).reshape(-1, 2)
    road_right, road_left = edges[:, 0], edges[:, 1]
    # a neighbour counts where it reaches onto the road beside the group: one off the road (a car parked beyond
    # the kerb, nearer than another one further out) narrows no gap on it
    on_road = (d_hi[None, :] > road_right[:, None]) & (d_lo[None, :] < road_left[:, None])
    s_overlap = (s_lo[:, None] <= s_hi[None, :]) & (s_hi[:, None] >= s_lo[None, :]) & on_road
    below = s_overlap & (d_hi[None, :] < d_lo[:, None])
    above = s_overlap & (d_lo[None, :] > d_hi[:, None])
    below_lo = np.maximum(road_right, np.where(below, d_hi[None, :], -np.inf).max(axis=1))
    above_hi = np.minimum(road_left, np.where(above, d_lo[None, :], np.inf).min(axis=1))
    # an obstacle reaching past a road edge leaves the road itself as the gap on its other side
    below_hi = np.minimum(d_lo, road_left)
    above_lo = np.maximum(d_hi, road_right)

    members: dict[int, list[str]] = {}
    for o, g in zip(obstacles, group_of):
        members.setdefault(int(g), []).append(o.id)
    kept = [group_side(members[int(g)], held or {}) for g in group_of]
    margin_below = np.array([config.kept_gap_margin if k is Side.UPPER else config.gap_margin for k in kept])
    margin_above = np.array([config.kept_gap_margin if k is Side.LOWER else config.gap_margin for k in kept])
    gaps_below = _gaps(below_lo, below_hi, ego.width, margin_below, config)
    gaps_above = _gaps(above_lo, above_hi, ego.width, margin_above, config)
    return {
        o.id: Gaps(obstacle_id=o.id, group=tuple(members[int(g)]), below=gaps_below[i], above=gaps_above[i],
                   s_min=float(s_lo[i]))
        for i, (o, g) in enumerate(zip(obstacles, group_of))
    }


def group_side(group: Sequence[str], held: Mapping[str, Side]) -> Side | None:
    """The LOWER/UPPER side the members of a group hold, None unless those holding one agree."""
    sides = {held[m] for m in group if held.get(m) in (Side.LOWER, Side.UPPER)}
    return sides.pop() if len(sides) == 1 else None


def _boxes(obstacles: list[FrenetObstacle]) -> Array:
    """Per-obstacle [s_min, s_max, d_min, d_max] (n, 4), one reduction over all points."""
    counts = np.array([o.points.shape[0] for o in obstacles])
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    points = np.concatenate([o.points for o in obstacles], axis=0)
    lo = np.minimum.reduceat(points, starts, axis=0)
    hi = np.maximum.reduceat(points, starts, axis=0)
    return np.column_stack((lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]))


def _merge_overlapping(box: Array) -> tuple[Array, NDArray[np.intp]]:
    """Per obstacle: the box of its overlap group (n, 4) and a group label (n,).

    Each pass grows every obstacle's box to the union of the boxes overlapping it, until nothing
    changes; then overlapping boxes are equal (each contains the other), so overlap is the
    group relation and the label is the first member's index. Usually one or two passes.
    """
    while True:
        s_lo, s_hi, d_lo, d_hi = box.T
        overlap = (
            (s_lo[:, None] <= s_hi[None, :])
            & (s_hi[:, None] >= s_lo[None, :])
            & (d_lo[:, None] <= d_hi[None, :])
            & (d_hi[:, None] >= d_lo[None, :])
        )
        grown = np.column_stack(
            (
                np.where(overlap, s_lo[None, :], np.inf).min(axis=1),
                np.where(overlap, s_hi[None, :], -np.inf).max(axis=1),
                np.where(overlap, d_lo[None, :], np.inf).min(axis=1),
                np.where(overlap, d_hi[None, :], -np.inf).max(axis=1),
            )
        )
        if np.array_equal(grown, box):
            return box, np.argmax(overlap, axis=1)
        box = grown


def _gaps(lo: Array, hi: Array, width: float, margin: Array, config: DecisionConfig) -> list[Gap]:
    """Gap records for the intervals [lo[i], hi[i]], fitting with margin[i] (vectorised costs)."""
    gap_width = hi - lo
    fits = gap_width >= width + margin
    ref_lo, ref_hi = lo + 0.5 * width, hi - 0.5 * width
    d_target = np.where(ref_lo <= ref_hi, np.clip(0.0, ref_lo, ref_hi), np.nan)
    with np.errstate(invalid="ignore"):
        cost = np.where(fits, config.w_deviation * np.abs(d_target) - config.w_width * gap_width, np.inf)
    # .tolist() yields Python floats/bools in one call, far cheaper than per-element float()
    columns = (lo.tolist(), hi.tolist(), gap_width.tolist(), fits.tolist(), d_target.tolist(), cost.tolist())
    return [Gap(lo=a, hi=b, width=w, fits=f, d_target=t, cost=c) for a, b, w, f, t, c in zip(*columns)]


# -- the decision tree -------------------------------------------------------------------
def forced_side(gaps: Gaps) -> Side | None:
    """The tree's answer when at most one gap fits; None when both fit and the policy decides."""
    if gaps.above.fits and gaps.below.fits:
        return None
    if gaps.above.fits:
        return Side.LOWER
    if gaps.below.fits:
        return Side.UPPER
    return Side.BLOCKED


def cost_side(gaps: Gaps, config: DecisionConfig) -> Side:
    """Side of the cheaper gap when both fit; ties go to `config.tie_break`."""
    cheaper = gaps.cheaper
    if cheaper is not None:
        return cheaper
    # passing on the left of O means O bounds the corridor from below
    return Side.LOWER if config.tie_break == "left" else Side.UPPER


def _tree(gaps: Gaps, both_fit: Callable[[Gaps], Side]) -> Side:
    """Fig. 3: the forced side, or the policy's `both_fit` choice when both gaps fit."""
    forced = forced_side(gaps)
    return both_fit(gaps) if forced is None else forced


def gap_for(gaps: Gaps, side: Side) -> Gap:
    """The gap the ego uses when O is on `side` (LOWER → the gap above O)."""
    return gaps.above if side is Side.LOWER else gaps.below


def to_partition(sides: Mapping[str, Side], policy: str) -> Partition:
    """The sides per obstacle id as a Partition, in the order of `sides`."""
    by_side: dict[Side, list[str]] = {side: [] for side in Side}
    for oid, side in sides.items():
        by_side[side].append(oid)
    return Partition(
        lower=tuple(by_side[Side.LOWER]),
        upper=tuple(by_side[Side.UPPER]),
        risk=tuple(by_side[Side.RISK]),
        blocked=tuple(by_side[Side.BLOCKED]),
        policy=policy,
    )


# -- policies ----------------------------------------------------------------------------
class DecisionPolicy(Protocol):
    """Partitions the static obstacles of a scene into lower / upper / risk / blocked sets."""

    name: str

    def partition(self, scene: FrenetScene, ego: Vehicle, gaps: Mapping[str, Gaps] | None = None) -> Partition:
        """`gaps`: the scene's gaps when already measured (with the held sides' margins), else measured here."""
        ...


class CostPolicy:
    """Both gaps fit → the cheaper gap (paper Fig. 3, cost evaluation)."""

    name: str = "cost"

    def __init__(self, config: DecisionConfig) -> None:
        self.config = config

    def partition(self, scene: FrenetScene, ego: Vehicle, gaps: Mapping[str, Gaps] | None = None) -> Partition:
        gaps = find_gaps(scene, ego, self.config) if gaps is None else gaps
        return to_partition({oid: _tree(g, self._both_fit) for oid, g in gaps.items()}, self.name)

    def _both_fit(self, gaps: Gaps) -> Side:
        return cost_side(gaps, self.config)


class RiskPolicy:
    """Both gaps fit → the obstacle is left to the optimizer as a risk term (paper Fig. 3)."""

    name: str = "risk"

    def __init__(self, config: DecisionConfig) -> None:
        self.config = config

    def partition(self, scene: FrenetScene, ego: Vehicle, gaps: Mapping[str, Gaps] | None = None) -> Partition:
        gaps = find_gaps(scene, ego, self.config) if gaps is None else gaps
        return to_partition({oid: _tree(g, self._both_fit) for oid, g in gaps.items()}, self.name)

    @staticmethod
    def _both_fit(gaps: Gaps) -> Side:
        return Side.RISK


class HysteresisPolicy:
    """`cost` with memory: an obstacle keeps the side chosen earlier while that gap still fits,
    unless the other gap is cheaper by more than `hysteresis_margin`.

    The memory holds the last lower/upper side per obstacle id; a cycle in which the obstacle is
    blocked keeps the remembered side (a transient reading should not erase the preference), and
    ids no longer among the static obstacles are forgotten. Members of an overlap group share the
    remembered side only when all of them that have one agree. An id missing from up to
    `hysteresis_memory` consecutive frames (perception flicker) keeps its side.
    """

    name: str = "hysteresis"

    def __init__(self, config: DecisionConfig) -> None:
        self.config = config
        self._memory: dict[str, Side] = {}
        self._missing: dict[str, int] = {}  # consecutive frames each remembered id was not seen

    def reset(self) -> None:
        """Forget every remembered side."""
        self._memory.clear()
        self._missing.clear()

    def partition(self, scene: FrenetScene, ego: Vehicle, gaps: Mapping[str, Gaps] | None = None) -> Partition:
        gaps = find_gaps(scene, ego, self.config) if gaps is None else gaps
        sides = {oid: _tree(g, self._both_fit) for oid, g in gaps.items()}
        seen = {o.id for o in scene.static}
        self._missing = {oid: 0 if oid in seen else self._missing.get(oid, 0) + 1 for oid in self._memory}
        memory = {oid: side for oid, side in self._memory.items()
                  if self._missing[oid] <= self.config.hysteresis_memory}
        memory.update({oid: side for oid, side in sides.items() if side in (Side.LOWER, Side.UPPER)})
        self._memory = memory
        self._missing = {oid: self._missing.get(oid, 0) for oid in memory}
        return to_partition(sides, self.name)

    def _both_fit(self, gaps: Gaps) -> Side:
        choice = cost_side(gaps, self.config)
        remembered = {self._memory[m] for m in gaps.group if m in self._memory}
        if len(remembered) != 1:
            return choice
        previous = remembered.pop()
        if previous is choice:
            return choice
        # both gaps fit here, so keeping the previous side is always feasible
        gain = gap_for(gaps, previous).cost - gap_for(gaps, choice).cost
        return choice if gain > self.config.hysteresis_margin else previous


POLICY_CLASSES: dict[str, type] = {p.name: p for p in (CostPolicy, RiskPolicy, HysteresisPolicy)}


def make_policy(config: DecisionConfig, name: str | None = None) -> DecisionPolicy:
    """A fresh policy by name (default `config.policy`); raises UnknownPolicyError for unknown names."""
    name = config.policy if name is None else name
    try:
        cls = POLICY_CLASSES[name]
    except KeyError:
        raise UnknownPolicyError(
            f"unknown decision policy {name!r}; known: {', '.join(sorted(POLICY_CLASSES))}"
        ) from None
    return cls(config.model_copy(update={"policy": name}))
