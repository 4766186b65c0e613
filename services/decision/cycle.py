"""The Decision Governor across cycles: sides that hold under perception noise (issue 13).

Pure and clock-injected: a `FrenetScene` and the time in, a `Partition` out; no Zenoh, no
files. The in-process pipeline (composition/pipeline.py), the node (services/decision/node.py)
and the replay all call `SideKeeper.partition`, so they run the same rule whatever the policy.

Per cycle:
1. Association. Static obstacles are matched to the remembered ones by id, else to the nearest
   vanished one whose centre (s, d) was within `association_gate` (the id changed); memories
   not seen for `forget_after` are dropped.
2. Gaps are measured with the held sides (`find_gaps(held=…)`): a held side fits while its gap
   is at least the ego width + `kept_gap_margin` (< `gap_margin`: hysteresis on "fits"); once
   the obstacle was BLOCKED, the gap needs the full `gap_margin` again to reopen.
3. The policy proposes a side per obstacle (`cost`, `risk`, `hysteresis`, unchanged).
4. The rule, the same for every policy:
   - a held side is given up for the other only when the policy proposes something else and the
     other gap is cheaper by `switch_margin` (or the held one no longer fits), AND the other is
     still drivable from the ego's state before the obstacle; otherwise the held side stays, or,
     when the held gap no longer fits and the other is not drivable, the obstacle is BLOCKED (the
     ego stops short) while the ego can still stop before it at `stop_decel`, else the held side
     stays (braking alongside would be worse than squeezing through);
   - a BLOCKED obstacle reopens on its held side only if that side is drivable from where the ego
     now is (it may have stopped far from it); else it is decided afresh;
   - a first decision takes the proposed side if drivable, else the other one if it fits and is
     drivable, else BLOCKED; a RISK proposal (both gaps fit) stands while both sides are still
     drivable and becomes the one drivable side once only one is.
   A change of a held side (to the other one, or to BLOCKED) is debounced: it is made once it has
   been proposed for `switch_confirm_time`, or at once when the ego could not wait that long and
   still stop before the obstacle.
   Drivable: the lateral offset Δd from the ego's d to the gap's feasible interval for its
   reference point is within what a curvature-limited S-manoeuvre gives over the distance Δs
   left to the obstacle, Δd ≤ κ·Δs²/4 + Δs·tan φ (φ towards the gap), with
   κ = min(f·tan(δmax)/(ℓf+ℓr), a_lat/v²).
Members of an overlap group share one decision, as in the decision tree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.model import Corridor, EgoFrenet, FrenetScene, Partition, Side
from common.scenario import Vehicle
from services.decision.config import DecisionConfig
from services.decision.core import DecisionPolicy, Gap, Gaps, find_gaps, gap_for, group_side, to_partition

_PASSING = (Side.LOWER, Side.UPPER)
_MIN_SPEED = 0.5  # [m/s] below this the lateral-acceleration bound on κ is not the binding one


def other_side(side: Side) -> Side:
    """LOWER ↔ UPPER."""
    return Side.UPPER if side is Side.LOWER else Side.LOWER


@dataclass
class Memory:
    """What the governor remembers of one static obstacle."""

    side: Side | None  # the last LOWER/UPPER side it was given; None before any
    blocked: bool  # BLOCKED in the last cycle: its gap needs the full margin again to reopen
    pending: Side | None = None  # a change of the held side proposed but not yet confirmed
    pending_since: float = 0.0  # when it was first proposed [s]
    s: float = 0.0  # centre when last seen [m]
    d: float = 0.0  # [m]
    seen: float = 0.0  # time last seen [s]


def switch_curvature(ego: Vehicle, speed: float, config: DecisionConfig, lateral_accel: float | None = None) -> float:
    """κ a side change may use: a share of the steering limit, and a_lat/v² at the ego's speed [1/m] (a_lat:
    `lateral_accel` [m/s²], default switch_lateral_accel)."""
    kappa_max = math.tan(ego.max_steer) / (ego.lf + ego.lr)
    v = max(abs(speed), _MIN_SPEED)
    a_lat = config.switch_lateral_accel if lateral_accel is None else lateral_accel
    return min(config.switch_curvature_fraction * kappa_max, a_lat / (v * v))


def lateral_offset(gap: Gap, ego: Vehicle, d: float) -> float:
    """Signed offset from the ego's d to the gap's feasible interval [lo + w/2, hi − w/2] [m]; 0 inside."""
    lo, hi = gap.lo + 0.5 * ego.width, gap.hi - 0.5 * ego.width
    return min(max(d, lo), hi) - d if lo <= hi else math.nan


def drivable(gap: Gap, s_min: float, state: EgoFrenet, ego: Vehicle, config: DecisionConfig,
             lateral_accel: float | None = None) -> bool:
    """Whether the ego can still be inside `gap` when its front reaches s_min (S-manoeuvre bound; the curvature
    `switch_curvature` at `lateral_accel`)."""
    if not gap.fits:
        return False
    dd = lateral_offset(gap, ego, state.d)
    if dd == 0.0:
        return True
    ds = s_min - state.s - 0.5 * ego.length
    if not ds > 0.0:
        return False
    towards = math.tan(state.phi) * math.copysign(1.0, dd)  # heading already pointing at the gap helps
    reach = switch_curvature(ego, state.speed, config, lateral_accel) * ds * ds / 4.0 + ds * towards
    return abs(dd) <= reach


class SideKeeper:
    """The per-cycle memory and switch rule around one policy (see the module docstring)."""

    def __init__(self, policy: DecisionPolicy, config: DecisionConfig, ego: Vehicle):
        self.policy = policy  # may be swapped live; the memory of sides stays
        self.config = config
        self.ego = ego
        self.memory: dict[str, Memory] = {}
        self._followed = False  # this cycle: a car follows the ego in its lane (`_follower`)

    def reset(self) -> None:
        """Forget every remembered obstacle."""
        self.memory.clear()

    def adopt(self, scene: FrenetScene, corridor: Corridor, now: float, *, closed: bool = False) -> dict[str, Side]:
        """Take as held the sides another governor's corridor (the one bounds serves) gives the scene's static
        obstacles this keeper has no side for: LOWER where the corridor's open knots along the obstacle all lie
        above it (d_lb ≥ its d_max), UPPER where they all lie below (d_ub ≤ its d_min); nothing where the
        corridor overlaps it, is blocked or does not reach it. Returns the sides taken. `closed`: a corridor
        bounds closed for want of a governor (every knot blocked, the bounds those of the partition it held
        last): its knots with room (d_lb ≤ d_ub) count as open.

        A governor that starts mid-drive (restarted after a crash while bounds holds the old partition, or
        joining for a hand-over) thus keeps the sides the car is already taking. Deciding afresh, it may find
        neither gap drivable from where the ego is, beside the obstacle mid-manoeuvre: a first decision is then
        BLOCKED, the ego stops short of the obstacle and, standing too close to steer into either gap, never
        starts again (seen in `fcp chaos`: the governor killed as the ego was passing a parked car)."""
        taken: dict[str, Side] = {}
        open_knots = corridor.d_lb <= corridor.d_ub if closed else ~corridor.blocked
        for o in scene.static:
            m = self.memory.get(o.id)
            if m is not None and (m.side is not None or m.blocked):
                continue
            along = (corridor.s >= o.s_min) & (corridor.s <= o.s_max) & open_knots
            if not along.any():
                continue
            if np.all(corridor.d_lb[along] >= o.d_max):
                side = Side.LOWER
            elif np.all(corridor.d_ub[along] <= o.d_min):
                side = Side.UPPER
            else:
                continue
            self.memory[o.id] = Memory(side=side, blocked=False, s=o.s, d=o.d, seen=now)
            taken[o.id] = side
        return taken

    def partition(self, scene: FrenetScene, now: float) -> Partition:
        """One cycle's partition at time `now` [s] (any clock, used only for forgetting)."""
        self._associate(scene, now)
        self._followed = self._follower(scene)
        held = {oid: m.side for oid, m in self.memory.items() if m.side is not None}
        # a blocked obstacle's held gap reopens only with the full margin (two thresholds, no chatter)
        gaps = find_gaps(scene, self.ego, self.config,
                         held={oid: side for oid, side in held.items() if not self.memory[oid].blocked})
        proposal = self.policy.partition(scene, self.ego, gaps=gaps)
        sides: dict[str, Side] = {}
        for oid, g in gaps.items():
            if oid in sides:
                continue
            proposed = proposal.side_of(oid)
            reopening = any(self.memory[m].blocked for m in g.group if m in self.memory)
            kept = group_side(g.group, held)
            side = self.decide(g, Side.BLOCKED if proposed is None else proposed, kept, scene.ego, reopening)
            if kept is not None and not reopening:
                side = self._confirmed(g, kept, side, scene.ego, now)
            for member in g.group:
                sides[member] = side
        for oid, side in sides.items():
            memory = self.memory[oid]
            memory.blocked = side is Side.BLOCKED
            if side in _PASSING:
                memory.side = side
        return to_partition({oid: sides[oid] for oid in gaps}, proposal.policy)

    def decide(self, gaps: Gaps, proposed: Side, held: Side | None, state: EgoFrenet,
               reopening: bool = False) -> Side:
        """The rule of the module docstring for one obstacle (group); `reopening`: it was BLOCKED last
        cycle, so its held side is taken again only if it is drivable from where the ego now is."""
        can = {side: drivable(gap_for(gaps, side), gaps.s_min, state, self.ego, self.config) for side in _PASSING}
        if held is not None and reopening:
            # the ego stopped short, maybe far from the held gap: reopen like a first decision, held side first
            if can[held]:
                return held
            held = None
        if held is None:
            if proposed in _PASSING:
                if can[proposed]:
                    return proposed
                return other_side(proposed) if can[other_side(proposed)] else self._too_late(gaps, state)
            if proposed is Side.RISK:
                if all(can.values()):
                    return Side.RISK
                reachable = [side for side in _PASSING if can[side]]
                return reachable[0] if reachable else self._too_late(gaps, state)
            return proposed  # BLOCKED
        kept, other = gap_for(gaps, held), other_side(held)
        if not kept.fits:
            if can[other]:
                return other
            # too close to stop short: turning BLOCKED now would brake the ego into the obstacle's side
            return Side.BLOCKED if self._can_stop_before(gaps, state) else held
        # a held side is a commitment for every policy: a RISK proposal re-opens nothing by itself
        better = gap_for(gaps, other).cost + self.config.switch_margin < kept.cost
        return other if proposed is not held and better and can[other] else held

    def _confirmed(self, gaps: Gaps, held: Side, side: Side, state: EgoFrenet, now: float) -> Side:
        """`side` if it keeps `held` or has been proposed for `switch_confirm_time` (or the ego cannot wait
        that long and still stop before the obstacle), else `held`: a change of side is debounced."""
        members = [self.memory[m] for m in gaps.group if m in self.memory]
        if side is held:
            for m in members:
                m.pending = None
            return held
        if any(m.pending is not side for m in members):
            for m in members:
                m.pending, m.pending_since = side, now
        since = min((m.pending_since for m in members), default=now)
        wait = self.config.switch_confirm_time
        if now - since >= wait or not self._can_stop_before(gaps, state, after=max(state.speed, 0.0) * wait):
            for m in members:
                m.pending = None
            return side
        return held

    def _can_stop_before(self, gaps: Gaps, state: EgoFrenet, after: float = 0.0) -> bool:
        """Whether the ego's front can stop before the obstacle at `stop_decel`, v²/(2a) [m], after
        driving on for `after` [m] first."""
        room = gaps.s_min - state.s - 0.5 * self.ego.length - after
        return room > state.speed * state.speed / (2.0 * self.config.stop_decel)

    def _too_late(self, gaps: Gaps, state: EgoFrenet) -> Side:
        """No side drivable for a first decision: alongside or past the obstacle the ego is where it is
        (the fitting gap nearest its d); ahead of it, BLOCKED — unless stopping short needs more than stop_decel:
        then a side drivable at the lateral acceleration the stop would need (up to evasive_lateral_accel) is
        taken, the swerve being no harsher than the stop; with a car following in the ego's lane (`followed`) a
        side drivable at evasive_lateral_accel is taken rather than a stop in front of it (a car behind may not
        stop for it: CommonRoad's recorded traffic does not react)."""
        room = gaps.s_min - state.s - 0.5 * self.ego.length
        if room > 0.0:
            followed = self._followed
            if self._can_stop_before(gaps, state) and not followed:
                return Side.BLOCKED
            stop = state.speed * state.speed / (2.0 * room)
            stop = self.config.evasive_lateral_accel if followed else min(stop, self.config.evasive_lateral_accel)
            reachable = [(abs(lateral_offset(gap_for(gaps, side), self.ego, state.d)), side) for side in _PASSING
                         if drivable(gap_for(gaps, side), gaps.s_min, state, self.ego, self.config, stop)]
            return min(reachable)[1] if reachable else Side.BLOCKED
        fitting = [(abs(lateral_offset(gap_for(gaps, side), self.ego, state.d)), side) for side in _PASSING
                   if gap_for(gaps, side).fits]
        return min(fitting)[1] if fitting else Side.BLOCKED

    def _follower(self, scene: FrenetScene) -> bool:
        """A moving obstacle behind the ego within `follower_range`, coming its way (ṡ > 1 m/s) with its body
        across from the ego's (half-widths, no clearance): a car that would run into the ego stopping in its lane."""
        ego = scene.ego
        for o in scene.dynamic:
            if not o.dynamic or o.vs <= 1.0:
                continue
            s_max = float(o.points[:, 0].max())
            behind = ego.s - 0.5 * self.ego.length
            if not (s_max < behind and behind - s_max <= self.config.follower_range):
                continue
            d_lo, d_hi = float(o.points[:, 1].min()), float(o.points[:, 1].max())
            if d_lo < ego.d + 0.5 * self.ego.width and d_hi > ego.d - 0.5 * self.ego.width:
                return True
        return False

    def _associate(self, scene: FrenetScene, now: float) -> None:
        """Match the scene's static obstacles to the memory (by id, else nearest within the gate)."""
        current = {o.id for o in scene.static}
        vanished = {oid: m for oid, m in self.memory.items() if oid not in current}
        for o in scene.static:
            m = self.memory.get(o.id)
            if m is None and vanished:
                dist, oid = min((math.hypot(v.s - o.s, v.d - o.d), oid) for oid, v in vanished.items())
                if dist <= self.config.association_gate:
                    m = self.memory.pop(oid)
                    del vanished[oid]
            if m is None:
                m = Memory(side=None, blocked=False, s=o.s, d=o.d, seen=now)
            m.s, m.d, m.seen = o.s, o.d, now
            self.memory[o.id] = m
        for oid, m in vanished.items():
            if now - m.seen > self.config.forget_after:
                del self.memory[oid]
