"""Speed planning and control downstream of the path planner (the paper's path-speed decomposition).

`plan_speed` turns the local path into a speed profile: curvature, stop and fallback limits by
forward/backward passes, then a choice among candidate profiles against the dynamic obstacles'
predictions, after the multi-profile speed planner the paper cites (MPQP, Añon et al. 2024).
`Controller` tracks path and profile: a speed PID with the profile's acceleration as feedforward,
and pure pursuit at the centre of mass for the steering. Pure: no transport, no files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from common.geometry import box_corners, convex_overlaps
from common.model import Array, EgoState, FrenetObstacle, Path, PathResult, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig


class SpeedDecision(StrEnum):
    CRUISE = "cruise"  # cruise speed (or max_accel towards it) everywhere ahead
    CURVE_LIMITED = "curve_limited"  # v²|κ| ≤ lat_accel_max lowers the speed somewhere ahead
    STOP = "stop"  # a blocked corridor or a BLOCKED path ahead: stop before it
    OBSTRUCTED = "obstructed"  # the path runs into a static obstacle: stop short of it
    YIELD = "yield"  # slow or stop to let a dynamic obstacle go first
    PASS = "pass"  # a dynamic obstacle crosses the path, but the nominal profile clears it in time
    FALLBACK = "fallback"  # the path is a fallback: slow, and stop before its end


@dataclass(frozen=True)
class SpeedProfile:
    """Speed along the local path at its knots.

    `s` are the path's knots [m], `l` the arc length along the path there [m], `v` the planned
    speed [m/s], `t` the arrival time from now [s] (0 for knots behind the ego, inf beyond a stop),
    `accel` the constant acceleration on the segment from each knot to the next [m/s²] (last 0):
    between knots v² = v[k+1]² − 2·accel[k]·(l[k+1] − l), which on the ego's segment passes
    through the ego's own speed.
    """

    s: Array
    l: Array
    v: Array
    t: Array
    accel: Array
    decision: SpeedDecision
    stop_s: float | None = None  # where the profile comes to rest [m]
    obstacle_id: str | None = None  # the dynamic obstacle yielded to or passed, the static one OBSTRUCTED by
    cost: float = 0.0  # lost time against cruising + comfort [s]

    def speed_at(self, s: float) -> float:
        """Planned speed at s [m/s] (held beyond the ends)."""
        if s <= self.s[0]:
            return float(self.v[0])
        if s >= self.s[-1]:
            return float(self.v[-1])
        k = self._segment(s)
        l = float(np.interp(s, self.s, self.l))
        return math.sqrt(max(float(self.v[k + 1] ** 2 - 2.0 * self.accel[k] * (self.l[k + 1] - l)), 0.0))

    def accel_at(self, s: float) -> float:
        """Planned acceleration at s [m/s²] (0 beyond the last knot)."""
        return 0.0 if s >= self.s[-1] else float(self.accel[self._segment(s)])

    def _segment(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2))


# -- geometry along the path ----------------------------------------------------------------
@dataclass(frozen=True)
class _Track:
    """The path's knots in arc length l [m] (speed is along the driven curve, not along s) and the ego on it."""

    s: Array
    l: Array
    s_ego: float
    l_ego: float
    k0: int  # first knot at or ahead of the ego

    @classmethod
    def of(cls, path: Path, ego_s: float) -> _Track:
        s = np.asarray(path.s, dtype=float)
        steps = np.maximum(np.hypot(np.diff(path.x), np.diff(path.y)), 1e-9)
        l = np.r_[0.0, np.cumsum(steps)]
        k0 = int(np.searchsorted(s, ego_s, side="left"))
        track = cls(s=s, l=l, s_ego=ego_s, l_ego=0.0, k0=k0)
        return cls(s=s, l=l, s_ego=ego_s, l_ego=float(track.l_of(ego_s)), k0=k0)

    def l_of(self, s: Array | float) -> Array:
        """s → arc length, extended straight beyond the ends."""
        s = np.asarray(s, dtype=float)
        inside = np.interp(s, self.s, self.l)
        return inside + np.minimum(s - self.s[0], 0.0) + np.maximum(s - self.s[-1], 0.0)

    def s_of(self, l: Array | float) -> Array:
        """Arc length → s, extended straight beyond the ends."""
        l = np.asarray(l, dtype=float)
        inside = np.interp(l, self.l, self.s)
        return inside + np.minimum(l - self.l[0], 0.0) + np.maximum(l - self.l[-1], 0.0)


def _backward(cap: Array, l: Array, decel: float) -> Array:
    """Largest speeds ≤ cap from which every later cap is reachable at `decel` [m/s]."""
    v = cap.copy()
    for k in range(len(v) - 2, -1, -1):
        v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2.0 * decel * (l[k + 1] - l[k])))
    return v


@dataclass(frozen=True)
class _Stop:
    envelope: Array  # speed bound at the knots [m/s]
    s: float  # where it comes to rest [m]


def _stop(track: _Track, s_stop: float, v0: float, vehicle: Vehicle, config: TrackerConfig) -> _Stop:
    """Bound that brings the ego to rest at the last knot at or before s_stop.

    Snapping to a knot keeps the stop from creeping past s_stop, since the speed between knots is
    interpolated. Braking is comfort_decel where that suffices, up to max_decel where it must;
    if even max_decel cannot stop in time, the stop moves to the nearest knot it can reach.
    """
    k = int(np.searchsorted(track.s, s_stop, side="right")) - 1
    l_stop = float(track.l[k]) if k >= 0 else float(track.l_of(s_stop))
    if float(track.l_of(s_stop)) <= track.l_ego and v0**2 / (2.0 * vehicle.max_decel) <= config.stop_margin:
        # The ego is at or past the stop already (it held there, or overshot it) and slow enough to
        # rest within the margin: rest now. Moving the stop to the next knot instead would creep,
        # since the knots move on with the ego. Faster, it rests where max_decel brings it to rest,
        # below, which is where the conflict checks must see it.
        return _Stop(envelope=np.zeros_like(track.l), s=track.s_ego)
    if v0 > 0.0 and (l_stop <= track.l_ego or v0**2 / (2.0 * (l_stop - track.l_ego)) > vehicle.max_decel):
        earliest = track.l_ego + v0**2 / (2.0 * vehicle.max_decel)
        k = int(np.searchsorted(track.l, earliest - 1e-9, side="left"))
        l_stop = float(track.l[k]) if k < len(track.l) else earliest
    dist = l_stop - track.l_ego
    need = v0**2 / (2.0 * dist) if dist > 0.0 else 0.0
    decel = min(max(need, config.comfort_decel), vehicle.max_decel)
    envelope = np.sqrt(2.0 * decel * np.maximum(l_stop - track.l, 0.0))
    return _Stop(envelope=envelope, s=float(track.s_of(l_stop)))


@dataclass(frozen=True)
class _Candidate:
    v: Array  # at the knots [m/s]
    accel: Array  # on the segment from each knot [m/s²]
    t: Array  # arrival times at the knots [s]
    node_l: Array  # timeline nodes: the ego, then the knots ahead [m]
    node_t: Array  # [s]
    node_v: Array  # [m/s]
    stop_s: float | None


def _profile(envelope: Array, track: _Track, v0: float, vehicle: Vehicle, stop_s: float | None) -> _Candidate:
    """Forward pass from the ego's speed at max_accel under `envelope`, and its timeline."""
    v_start = min(v0, math.sqrt(max(float(np.interp(track.l_ego, track.l, envelope**2)), 0.0)))
    v = np.minimum(envelope, v_start)  # knots behind the ego: not driven, kept consistent
    prev_l, prev_v = track.l_ego, v_start
    for k in range(track.k0, len(v)):
        v[k] = min(envelope[k], math.sqrt(prev_v**2 + 2.0 * vehicle.max_accel * max(track.l[k] - prev_l, 0.0)))
        prev_l, prev_v = track.l[k], v[k]
    accel = _accel(v, track.l)
    k0 = track.k0
    if 0 < k0 < len(v) and track.l[k0] > track.l_ego:
        # The segment the ego is on carries the forward pass's acceleration from the ego's (l, v),
        # so that the controller reads the ego's own speed there; the knot behind is extrapolated.
        a0 = (v[k0] ** 2 - v_start**2) / (2.0 * (track.l[k0] - track.l_ego))
        # within the car's limits: an ego a rounding error short of knot k0 divides rounding noise by ~0
        a0 = min(max(a0, -vehicle.max_decel), vehicle.max_accel)
        v[k0 - 1] = math.sqrt(max(v_start**2 - 2.0 * a0 * (track.l_ego - track.l[k0 - 1]), 0.0))
        accel[k0 - 1] = a0
    node_l = np.r_[track.l_ego, track.l[track.k0 :]]
    node_v = np.r_[v_start, v[track.k0 :]]
    dl, vsum = np.diff(node_l), node_v[:-1] + node_v[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(dl <= 0.0, 0.0, np.where(vsum > 0.0, 2.0 * dl / vsum, np.inf))
    node_t = np.r_[0.0, np.cumsum(dt)]
    t = np.zeros_like(v)
    t[track.k0 :] = node_t[1:]
    return _Candidate(v=v, accel=accel, t=t, node_l=node_l, node_t=node_t, node_v=node_v, stop_s=stop_s)


@dataclass(frozen=True)
class _Timeline:
    """The ego along a candidate, sampled in time: s [m], v [m/s] at τ [s]."""

    tau: Array
    s: Array
    v: Array


def _sample(c: _Candidate, track: _Track, tau: Array) -> _Timeline:
    last = int(np.flatnonzero(np.isfinite(c.node_t))[-1])
    t_n, l_n, v_n = c.node_t[: last + 1], c.node_l[: last + 1], c.node_v[: last + 1]
    i = np.clip(np.searchsorted(t_n, tau, side="right") - 1, 0, last)
    r = tau - t_n[i]
    nxt = np.minimum(i + 1, last)
    span = t_n[nxt] - t_n[i]
    a = np.where((i < last) & (span > 0.0), (v_n[nxt] - v_n[i]) / np.where(span > 0.0, span, 1.0), 0.0)
    # Past the last finite node the ego is either at rest or has run off the path's end at its last speed.
    v = np.maximum(v_n[i] + a * r, 0.0)
    l = l_n[i] + v_n[i] * r + 0.5 * a * r**2
    return _Timeline(tau=tau, s=track.s_of(l), v=v)


# -- dynamic obstacles ------------------------------------------------------------------------
@dataclass(frozen=True)
class _Mover:
    """A dynamic obstacle's predicted centre (t, s, d, ṡ) and its half extents in s and d [m]."""

    id: str
    t: Array
    s: Array
    d: Array
    s_dot: Array
    half_length: float
    half_width: float

    @classmethod
    def of(cls, o: FrenetObstacle, config: TrackerConfig) -> _Mover:
        shape = next((a for a in (o.footprint, o.outline, o.points) if a is not None and len(a)), None)
        half_l, half_w = (0.0, 0.0) if shape is None else tuple(0.5 * float(x) for x in np.ptp(shape, axis=0))
        if o.prediction is not None and len(o.prediction) > 0:
            p = np.asarray(o.prediction, dtype=float)
            t, s, d = p[:, 0], p[:, 1], p[:, 2]
            s_dot = np.gradient(s, t) if len(t) > 1 else np.full(1, o.vs)
        else:
            t = np.arange(0.0, config.horizon + 0.5 * config.speed_profile_dt, config.speed_profile_dt)
            s, d, s_dot = o.s + o.vs * t, o.d + o.vd * t, np.full_like(t, o.vs)
        return cls(id=o.id, t=t, s=s, d=d, s_dot=s_dot, half_length=half_l, half_width=half_w)

    def at(self, tau: Array) -> tuple[Array, Array, Array, Array]:
        """(valid, s, d, ṡ) at the times τ; valid from the prediction's start on.

        Beyond the prediction's end the obstacle keeps its last ṡ and its last d: a prediction
        shorter than the check must not read as the obstacle vanishing, and its lateral velocity,
        noisy for a car that follows its lane, would carry it out of (or into) the ego's band.
        """
        valid = tau >= self.t[0] - 1e-9
        late = np.maximum(tau - self.t[-1], 0.0)
        s = np.interp(tau, self.t, self.s) + late * float(self.s_dot[-1])
        return valid, s, np.interp(tau, self.t, self.d), np.interp(tau, self.t, self.s_dot)


@dataclass(frozen=True)
class _Conflicts:
    """Space-time checks of candidates against the movers on one path."""

    path: Path
    track: _Track
    movers: tuple[_Mover, ...]
    tau: Array
    ego_half_length: float
    ego_half_width: float
    config: TrackerConfig
    passing: frozenset[str] = frozenset()
    yielding: frozenset[str] = frozenset()

    def d_path(self, s: Array) -> Array:
        return np.interp(s, self.path.s, self.path.d)

    def lateral_limit(self, m: _Mover) -> float:
        # hysteresis: the one yielded to must clear a wider band before the ego stops yielding,
        # so that lateral noise in its prediction does not flip the decision between cycles
        wider = self.config.yield_lateral_hysteresis if m.id in self.yielding else 0.0
        return self.ego_half_width + m.half_width + self.config.lateral_clearance + wider

    def first(self, ego: _Timeline) -> tuple[float, _Mover] | None:
        """Earliest conflict of the ego's timeline with a mover: the ego's s there [m] and the mover, or None.

        The timeline is checked on past its end (the horizon) with the ego braking at comfort_decel
        to rest, until rest_horizon: a candidate must leave the ego a safe stop, so that one that
        ends just short of a conflict the predictions still hold (a crawl into the oncoming car's
        band, a rest inside it) is not taken for free.
        """
        tl = self._with_tail(ego)
        best: tuple[int, _Mover] | None = None
        for m in self.movers:
            valid, so, do, sdo = m.at(tl.tau)
            half = m.half_length + self.ego_half_length
            gap = so - tl.s
            closing = np.maximum(tl.v - sdo, 0.0)
            # once committed to go first, only a real overlap (no time-gap margin) revokes it
            margin = 0.0 if m.id in self.passing else self.config.time_gap
            hit = (
                valid
                & (np.abs(self.d_path(tl.s) - do) < self.lateral_limit(m))
                & (gap > -half)
                & (gap < half + margin * closing)
            )
            idx = np.flatnonzero(hit)
            if idx.size and (best is None or idx[0] < best[0]):
                best = (int(idx[0]), m)
        return None if best is None else (float(tl.s[best[0]]), best[1])

    def _with_tail(self, ego: _Timeline) -> _Timeline:
        dt, decel = self.config.speed_profile_dt, self.config.comfort_decel
        n = int(round(max(self.config.rest_horizon - float(ego.tau[-1]), 0.0) / dt))
        if n == 0:
            return ego
        r = dt * np.arange(1, n + 1)
        v_end = float(ego.v[-1])
        r_stop = np.minimum(r, v_end / decel)
        l_end = float(self.track.l_of(float(ego.s[-1])))
        l = l_end + v_end * r_stop - 0.5 * decel * r_stop**2
        return _Timeline(
            tau=np.r_[ego.tau, ego.tau[-1] + r],
            s=np.r_[ego.s, self.track.s_of(l)],
            v=np.r_[ego.v, np.maximum(v_end - decel * r, 0.0)],
        )

    def entry(self, m: _Mover) -> float | None:
        """Smallest s ahead where the ego's centre, at rest, would be touched by m within rest_horizon [m];
        None if m never comes there (or comes from behind: a follower is not the ego's to stop for).

        The ego at rest at s conflicts with m when |s_m − s| < the half-lengths while
        |d_path(s) − d_m| < the lateral limit, so the conflict is computed on the path: for an
        obstacle moving along the road (an oncoming car) it starts where the path enters the
        obstacle's lateral band, taken back to the knot before, not where the obstacle is when the
        horizon ends.
        """
        tr = self.track
        half = m.half_length + self.ego_half_length
        tau = np.arange(0.0, self.config.rest_horizon + 0.5 * self.config.speed_profile_dt,
                        self.config.speed_profile_dt)
        valid, so, do, _ = m.at(tau)
        if not valid.any() or so[valid][0] + half <= tr.s_ego:
            return None
        so, do = so[valid], do[valid]
        k = np.arange(tr.k0, len(tr.s))
        if k.size == 0:
            return None
        s_k = tr.s[k]
        s_prev = tr.s[np.maximum(k - 1, 0)]
        lateral = np.abs(self.path.d[k][:, None] - do[None, :]) < self.lateral_limit(m)
        along = np.abs(so[None, :] - s_k[:, None]) < half
        hit = lateral & along & (so[None, :] + half > tr.s_ego)
        if not hit.any():
            return None
        lower = np.maximum(so[None, :] - half, np.minimum(s_prev, s_k)[:, None])
        return float(np.min(np.where(hit, lower, np.inf)))


    def band_start(self, s_conflict: float, m: _Mover) -> float | None:
        """The knot before the stretch of path, ending at s_conflict, that lies in m's lateral band
        (m's d where it comes nearest to s_conflict) [m]; None when that stretch starts at the ego
        or the conflict is not in the band.

        A stop there lets the ego drive earlier stretches of the band that it clears before m gets
        there (a detour around a parked car long before the oncoming car arrives), which a stop at
        the first entry (`entry`) would refuse, with a hard brake, as the ego is already in it.
        """
        tr = self.track
        d_m = float(m.d[int(np.argmin(np.abs(m.s - s_conflict)))])
        k = np.arange(tr.k0, int(np.searchsorted(tr.s, s_conflict, side="right")))
        if k.size == 0:
            return None
        inside = np.abs(self.path.d[k] - d_m) < self.lateral_limit(m)
        if not inside[-1]:
            return None
        out = np.flatnonzero(~inside)
        return None if out.size == 0 else float(tr.s[k[out[-1]]])


# -- static obstacles ------------------------------------------------------------------------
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


def _cost(tl: _Timeline, cruise: float, config: TrackerConfig) -> float:
    """Lost time against cruising over the horizon + comfort_weight·∫a² dt [s] (the MPQP cost, sampled)."""
    horizon = float(tl.tau[-1])
    progress = float(tl.s[-1] - tl.s[0])
    accel = np.diff(tl.v) / config.speed_profile_dt
    return horizon - progress / cruise + config.comfort_weight * float(np.sum(accel**2) * config.speed_profile_dt)


def _accel(v: Array, l: Array) -> Array:
    return np.r_[(v[1:] ** 2 - v[:-1] ** 2) / (2.0 * np.diff(l)), 0.0]


def plan_speed(
    path: Path,
    status: PathStatus,
    ego: EgoState,
    ego_s: float,
    cruise_speed: float,
    vehicle: Vehicle,
    stop_s: float | None = None,
    dynamic: Sequence[FrenetObstacle] = (),
    config: TrackerConfig | None = None,
    yielding_to: frozenset[str] = frozenset(),
    passing: frozenset[str] = frozenset(),
    stop_lines: Mapping[str, float] | None = None,
    static: Sequence[FrenetObstacle] = (),
) -> SpeedProfile:
    """Speed profile along `path` from the ego at s = ego_s.

    `yielding_to` holds the ids the ego decided earlier to let go first: while such an obstacle
    still crosses the path's band ahead, the ego keeps stopping before it instead of re-weighing
    "go first" (a decision that flips between cycles lets the ego creep into the conflict);
    for the ids in `passing` (the ego decided to go first) only a real overlap, without the
    time-gap margin, makes it yield. `stop_lines` holds, per id yielded to, where the ego
    committed earlier to stop [m]: the stop never moves past it while the yield lasts, since the
    path's conflict band starts wherever the path leaves the lane, which moves on as the ego
    creeps; a yielded-to obstacle also counts as conflicting within a band widened by
    yield_lateral_hysteresis.

    Static limits: v ≤ min(cruise, max_speed, √(lat_accel_max/|κ|)) (from above cruise or a
    curve's bound, slowing to it at comfort_decel); rest at stop_s − stop_margin when a blocked corridor or a BLOCKED
    path (`stop_point`) ends the path at stop_s, and stop_margin short of the first knot where the
    ego's footprint on the path would touch one of the `static` obstacles (`first_static_hit`);
    a BLOCKED path without a stop_s rests stop_margin before its end; on a FALLBACK path
    v ≤ fallback_speed_factor·cruise and rest where comfort_decel brings the ego to rest (a
    fallback is the last path, not a plan: it is followed only to stop on it). A backward pass
    at comfort_decel (a stop at up to max_decel when it must) and a forward pass at max_accel from
    the ego's speed make it feasible. Speeds are along the driven
    curve (arc length of the knots' x, y), the knots are indexed by s.

    Decision: YIELD when a candidate other than the nominal is taken, else FALLBACK, OBSTRUCTED
    (the static check's stop comes first), STOP, PASS
    (a dynamic obstacle crosses the path but the nominal clears it), CURVE_LIMITED, CRUISE, in
    that order.

    Dynamic obstacles, after MPQP (Añon et al. 2024), which solves one QP per gap and keeps the
    cheapest feasible: here each candidate is closed-form — the time-optimal forward/backward
    profile under its own bound — instead of a QP, and the gaps are "go first" (the nominal
    profile), "go after by slowing" (cruise scaled by each `yield_speed_fractions`), "stop
    before where the obstacle crosses" and "stop before the stretch of its band where the
    conflict lies" (`_Conflicts.band_start`). A candidate is feasible when no sample in time has the
    obstacle within half-lengths (+ time_gap·closing speed, ahead of the ego) along s and within
    half-widths + lateral_clearance across; the margin counts only the closing speed of an obstacle
    ahead, since one pulling away or behind is not the ego's to avoid. Cost: lost time + comfort.
    With no feasible candidate the earliest stop is taken. Predictions are (t, s, d) rows with t
    counted from now [s]; an obstacle without one moves at its (ṡ, ḋ) for `horizon`.
    """
    config = config or TrackerConfig()
    if len(path.s) < 2:
        raise ValueError("a path needs at least two knots")
    track = _Track.of(path, ego_s)
    v0 = max(float(ego.speed), 0.0)
    cruise = min(cruise_speed, vehicle.max_speed)
    if status is PathStatus.FALLBACK:
        cruise *= config.fallback_speed_factor
    kappa = np.abs(np.asarray(path.kappa, dtype=float))
    v_curve = np.where(kappa > 1e-12, np.sqrt(config.lat_accel_max / np.maximum(kappa, 1e-12)), np.inf)
    # Above cruise (a lowered cruise, a fallback) or a curve's bound (a sharper path from a new
    # cycle, right at the ego) the ego slows at comfort_decel, not at once: a bound it cannot
    # reach in comfort would only turn into an emergency brake.
    ramp = np.sqrt(np.maximum(v0**2 - 2.0 * config.comfort_decel * (track.l - track.l_ego), 0.0))
    cap = np.minimum(np.minimum(np.maximum(cruise, ramp), vehicle.max_speed), np.maximum(v_curve, ramp))
    envelope = _backward(cap, track.l, config.comfort_decel)

    stops = [] if stop_s is None else [stop_s - config.stop_margin]
    if status is PathStatus.BLOCKED and stop_s is None:
        stops.append(float(track.s[-1]) - config.stop_margin)
    if status is PathStatus.FALLBACK:
        # no path was found this cycle: the fallback (the last path) is only followed while braking to
        # rest at comfort_decel; a stopped ego stays stopped until a cycle plans a path again
        stops.append(float(track.s_of(track.l_ego + v0**2 / (2.0 * config.comfort_decel))))
    hit = first_static_hit(path, track, static, vehicle.length, vehicle.width, config.static_margin)
    if hit is not None:
        stops.append(hit.s - config.stop_margin)
    rest: float | None = None
    for s_stop in stops:
        st = _stop(track, s_stop, v0, vehicle, config)
        envelope = np.minimum(envelope, st.envelope)
        rest = st.s if rest is None else min(rest, st.s)

    if status is PathStatus.FALLBACK:
        decision = SpeedDecision.FALLBACK
    elif hit is not None and (stop_s is None or hit.s < stop_s):
        decision = SpeedDecision.OBSTRUCTED
    elif stop_s is not None or status is PathStatus.BLOCKED:
        decision = SpeedDecision.STOP
    elif np.any(v_curve[track.k0 :] < cruise):
        decision = SpeedDecision.CURVE_LIMITED
    else:
        decision = SpeedDecision.CRUISE
    static_id = hit.obstacle_id if decision is SpeedDecision.OBSTRUCTED else None

    nominal = _profile(envelope, track, v0, vehicle, rest)
    tau = np.arange(0.0, config.horizon + 0.5 * config.speed_profile_dt, config.speed_profile_dt)
    checks = _Conflicts(
        path=path,
        track=track,
        movers=tuple(_Mover.of(o, config) for o in dynamic),
        tau=tau,
        ego_half_length=0.5 * vehicle.length,
        ego_half_width=0.5 * vehicle.width,
        config=config,
        passing=passing,
        yielding=yielding_to,
    )

    def result(c: _Candidate, decision: SpeedDecision, obstacle_id: str | None, cost: float) -> SpeedProfile:
        return SpeedProfile(
            s=track.s.copy(), l=track.l, v=c.v, t=c.t, accel=c.accel, decision=decision,
            stop_s=c.stop_s, obstacle_id=obstacle_id, cost=cost,
        )

    for m in checks.movers:
        entry = checks.entry(m) if m.id in yielding_to else None
        if entry is not None:
            line = entry - config.stop_margin
            if stop_lines and m.id in stop_lines:
                line = min(line, stop_lines[m.id])
            st = _stop(track, line, v0, vehicle, config)
            held = _profile(np.minimum(envelope, st.envelope), track, v0, vehicle,
                            st.s if rest is None else min(rest, st.s))
            held_tl = _sample(held, track, tau)
            # a stop inside the conflict (the ego already in the band) is no refuge: re-weigh then
            if checks.first(held_tl) is None:
                return result(held, SpeedDecision.YIELD, m.id, _cost(held_tl, cruise, config))

    nominal_tl = _sample(nominal, track, tau)
    nominal_cost = _cost(nominal_tl, cruise, config)
    conflict = checks.first(nominal_tl)
    if conflict is None:
        crossing = next((m.id for m in checks.movers if checks.entry(m) is not None), None)
        if crossing is not None and decision in (SpeedDecision.CRUISE, SpeedDecision.CURVE_LIMITED):
            return result(nominal, SpeedDecision.PASS, crossing, nominal_cost)
        return result(nominal, decision, static_id, nominal_cost)

    # Go after the obstacle: slow down comfortably to a fraction of cruise, or stop before it crosses.
    candidates: list[_Candidate] = []
    for f in config.yield_speed_fractions:
        slow = np.minimum(envelope, np.maximum(f * cruise, ramp))
        candidates.append(_profile(slow, track, v0, vehicle, rest))
    stop_candidates: list[_Candidate] = []
    for m in checks.movers:
        entry = checks.entry(m)
        if entry is None:
            if m is not conflict[1]:
                continue
            entry = conflict[0]  # it meets the ego without crossing the path's band
        st = _stop(track, entry - config.stop_margin, v0, vehicle, config)
        s_rest = st.s if rest is None else min(rest, st.s)
        stop_candidates.append(_profile(np.minimum(envelope, st.envelope), track, v0, vehicle, s_rest))
    band = checks.band_start(*conflict)
    if band is not None:
        st = _stop(track, band - config.stop_margin, v0, vehicle, config)
        s_rest = st.s if rest is None else min(rest, st.s)
        candidates.append(_profile(np.minimum(envelope, st.envelope), track, v0, vehicle, s_rest))
    candidates += stop_candidates

    best: tuple[float, _Candidate] | None = None
    for c in candidates:
        tl = _sample(c, track, tau)
        if checks.first(tl) is None:
            cost = _cost(tl, cruise, config)
            if best is None or cost < best[0]:
                best = (cost, c)
    if best is None or _brakes_hard(best[1], track, config):
        # No way to go after it is clear of it, or only with a hard brake (it came into view late,
        # the ego is in its band already; such a stop may leave the ego at rest in its way). When
        # the footprints stay apart on the nominal profile (no time-gap margin; half the lateral
        # clearance, since the obstacle's perceived d is noisy), go first instead.
        apart = replace(checks, passing=checks.passing | {conflict[1].id},
                        config=config.model_copy(update={"lateral_clearance": 0.5 * config.lateral_clearance}))
        if apart.first(nominal_tl) is None:
            return result(nominal, SpeedDecision.PASS, conflict[1].id, nominal_cost)
    if best is None:
        chosen = min(stop_candidates, key=lambda c: c.stop_s if c.stop_s is not None else math.inf)
        best = (_cost(_sample(chosen, track, tau), cruise, config), chosen)
    return result(best[1], SpeedDecision.YIELD, conflict[1].id, best[0])



def _brakes_hard(c: _Candidate, track: _Track, config: TrackerConfig) -> bool:
    """True when the candidate decelerates beyond comfort_decel anywhere ahead of the ego."""
    return bool(np.any(c.accel[max(track.k0 - 1, 0) :] < -config.comfort_decel - 1e-9))


class SpeedPlanner:
    """`plan_speed` with the memory of whom the ego is yielding to (one per tracker)."""

    def __init__(self, vehicle: Vehicle, config: TrackerConfig | None = None):
        self.vehicle = vehicle
        self.config = config or TrackerConfig()
        self.yielding_to: frozenset[str] = frozenset()
        self.passing: frozenset[str] = frozenset()
        self.stop_lines: dict[str, float] = {}  # where the ego committed to stop for each id yielded to [m]

    def plan(self, path: Path, status: PathStatus, ego: EgoState, ego_s: float, cruise_speed: float,
             stop_s: float | None, dynamic: Sequence[FrenetObstacle],
             static: Sequence[FrenetObstacle] = ()) -> SpeedProfile:
        profile = plan_speed(path, status, ego, ego_s, cruise_speed, self.vehicle, stop_s, dynamic, self.config,
                             self.yielding_to, self.passing, self.stop_lines, static)
        seen = {o.id for o in dynamic}
        self.passing = frozenset({profile.obstacle_id} if profile.decision is SpeedDecision.PASS else set())
        kept = {i for i in self.yielding_to if i in seen}
        if profile.decision is SpeedDecision.YIELD and profile.obstacle_id is not None:
            kept.add(profile.obstacle_id)
        elif profile.obstacle_id not in kept:
            kept = set()  # the obstacle it yielded to no longer crosses the path ahead
        self.yielding_to = frozenset(kept)
        if profile.decision is SpeedDecision.YIELD and profile.obstacle_id in kept and profile.stop_s is not None:
            line = self.stop_lines.get(profile.obstacle_id, math.inf)
            self.stop_lines = {profile.obstacle_id: min(line, profile.stop_s)}
        self.stop_lines = {i: s for i, s in self.stop_lines.items() if i in kept}
        return profile


# -- control ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Control:
    """Actuation: acceleration [m/s²], steering angle δ [rad], and the profile speed aimed at [m/s]."""

    accel: float
    steer: float
    speed_target: float


@dataclass(frozen=True)
class PathPoint:
    """Foot point of a map point on the path polyline: s [m], map x, y [m], segment index, and the
    point's signed offset from the path [m] (left positive)."""

    s: float
    x: float
    y: float
    segment: int
    offset: float


def project(path: Path, x: float, y: float) -> PathPoint:
    """Nearest point of the path polyline to (x, y); before the first / past the last knot the end
    segments extend straight, so an ego slightly behind the path's start still gets s < s_0."""
    pts = np.c_[path.x, path.y]
    a, seg = pts[:-1], np.diff(pts, axis=0)
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-18)
    q = np.array([x, y], dtype=float)
    u = np.clip(np.einsum("ij,ij->i", q - a, seg) / seg_len2, 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(a + u[:, None] * seg - q, axis=1)))
    uk = float(np.dot(q - a[k], seg[k]) / seg_len2[k])
    lo = -math.inf if k == 0 else 0.0
    hi = math.inf if k == len(seg) - 1 else 1.0
    uk = min(max(uk, lo), hi)
    foot = a[k] + uk * seg[k]
    rel = q - foot
    norm = math.sqrt(seg_len2[k])
    offset = float(seg[k][0] * rel[1] - seg[k][1] * rel[0]) / norm
    s = float(path.s[k] + uk * (path.s[k + 1] - path.s[k]))
    return PathPoint(s=s, x=float(foot[0]), y=float(foot[1]), segment=k, offset=offset)


def _lookahead_point(path: Path, foot: PathPoint, distance: float) -> tuple[float, float]:
    """The point `distance` [m] of arc length ahead of the foot point, the last segment extended."""
    pts = np.c_[path.x, path.y]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    k = foot.segment
    target = arc[k] + math.hypot(foot.x - pts[k, 0], foot.y - pts[k, 1]) + distance
    if target <= arc[-1]:
        return float(np.interp(target, arc, pts[:, 0])), float(np.interp(target, arc, pts[:, 1]))
    end = pts[-1] - pts[-2]
    end = end / max(float(np.linalg.norm(end)), 1e-12)
    p = pts[-1] + (target - arc[-1]) * end
    return float(p[0]), float(p[1])


def pure_pursuit_steer(
    ego: EgoState, path: Path, vehicle: Vehicle, config: TrackerConfig, foot: PathPoint | None = None
) -> float:
    """Steering angle δ [rad] by pure pursuit at the centre of mass.

    The lookahead point lies ℓd = max(lookahead_min, lookahead_gain·v) of arc length ahead of the
    foot point. The circle through the centre of mass, tangent to its velocity direction ψ+β and
    through that point, has curvature κ = 2 sin α/D (α the angle from ψ+β to the point, D its
    distance); the centre of mass turns with curvature sin β/ℓr, so sin β = κ·ℓr and
    δ = atan(tan β·(ℓf+ℓr)/ℓr). β follows δ instantly in the kinematic model, so β is the one the
    new δ produces: the equation sin β/ℓr = 2 sin(α₀ − β)/D (α₀ from the yaw ψ) is solved for β,
    rather than taking β from the measured δ, which would feed δ back into itself with gain
    2ℓr/D > 1 and chatter.

    Why pure pursuit: the FCP path is already smooth and kinematically feasible (it comes from the
    same bicycle model with curvature limits), so a geometric tracker needs no model of its own;
    it is robust to speed and to noise, and it has one gain, the lookahead.
    """
    foot = foot or project(path, ego.x, ego.y)
    ld = max(config.lookahead_min, config.lookahead_gain * max(ego.speed, 0.0))
    px, py = _lookahead_point(path, foot, ld)
    dist = max(math.hypot(px - ego.x, py - ego.y), 1e-6)
    alpha0 = math.atan2(py - ego.y, px - ego.x) - ego.yaw
    alpha0 = math.atan2(math.sin(alpha0), math.cos(alpha0))
    lr, ratio = vehicle.lr, vehicle.lr / vehicle.wheelbase
    beta_max = math.atan(ratio * math.tan(vehicle.max_steer))

    def residual(beta: float) -> float:
        return math.sin(beta) / lr - 2.0 * math.sin(alpha0 - beta) / dist

    lo, hi = -beta_max, beta_max
    if residual(lo) >= 0.0:
        beta = lo
    elif residual(hi) <= 0.0:
        beta = hi
    else:
        for _ in range(48):  # bisection: residual increases with β on the bracket
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if residual(mid) < 0.0 else (lo, mid)
        beta = 0.5 * (lo + hi)
    delta = math.atan(math.tan(beta) / ratio)
    return float(np.clip(delta, -vehicle.max_steer, vehicle.max_steer))


class Controller:
    """Speed PID (feedforward: the profile's acceleration) and pure-pursuit steering, with the
    commanded acceleration's rate bounded (jerk-limited command stream).

    State: the PID integrator, with conditional integration so it does not wind up while the
    acceleration is saturated (by the actuator or by the jerk bound), and the last command.

    The command's rise is bounded by jerk_max and its fall by jerk_min per step, so that the profile's
    acceleration steps (it is piecewise constant along s) and the replanned profiles reach the
    car as ramps. The ramps lag: the profile is read speed_preview ahead of the ego, which
    centres the lag on the profile's steps. Emergency: when the ego is faster than the profile
    at its own place by more than emergency_speed_margin (a stop or a yield it cannot make
    within the comfort bound, a late conflict stop), the fall is bounded by emergency_jerk
    instead, so the ego brakes up to max_decel at once.
    """

    def __init__(self, vehicle: Vehicle, config: TrackerConfig | None = None):
        self.vehicle = vehicle
        self.config = config or TrackerConfig()
        self._integral = 0.0  # ∫(v_ref − v) dt [m]
        self._accel: float | None = None  # last commanded acceleration [m/s²]
        self.emergency = False  # the last step braked beyond the comfort jerk

    def reset(self) -> None:
        self._integral = 0.0
        self._accel = None
        self.emergency = False

    def _range(self, ego: EgoState, v_here: float, dt: float) -> tuple[float, float]:
        """Accelerations reachable this step [m/s²]: the actuator's limits within the jerk bounds."""
        cfg, veh = self.config, self.vehicle
        prev = float(ego.accel) if self._accel is None else self._accel
        prev = min(max(prev, -veh.max_decel), veh.max_accel)
        self.emergency = ego.speed > v_here + cfg.emergency_speed_margin
        fall = (cfg.emergency_jerk if self.emergency else cfg.jerk_min) * dt
        lo = max(prev - fall, -veh.max_decel)
        if not self.emergency:
            # come to rest at constant jerk: |a| ≤ √(2·jerk_max·v) reaches a = 0 as v reaches 0 (its rise is
            # exactly jerk_max, the bound on rises), instead of the step to 0 a braking car makes when it
            # stops; ≈ 0.15 m more to stop from 2 m/s², well inside stop_margin
            lo = max(lo, -math.sqrt(2.0 * cfg.jerk_max * max(ego.speed, 0.0)))
        return lo, min(prev + cfg.jerk_max * dt, veh.max_accel)

    def step(self, ego: EgoState, path: Path, profile: SpeedProfile, dt: float) -> Control:
        """One control step of dt [s] for the ego on `path` with `profile`."""
        cfg, veh = self.config, self.vehicle
        foot = project(path, ego.x, ego.y)
        s_ref = foot.s + max(ego.speed, 0.0) * cfg.speed_preview
        v_ref = profile.speed_at(s_ref)
        lo, hi = self._range(ego, profile.speed_at(foot.s), dt)
        error = v_ref - ego.speed
        integral = self._integral + error * dt
        if cfg.speed_ki > 0.0:
            bound = cfg.integral_limit / cfg.speed_ki
            integral = min(max(integral, -bound), bound)
        feedforward = profile.accel_at(s_ref)
        raw = feedforward + cfg.speed_kp * error + cfg.speed_ki * integral
        accel = min(max(raw, lo), hi)
        if accel == raw or (raw > accel) != (error > 0.0):
            self._integral = integral
        else:  # saturated and the error pushes further out: keep the integrator where it was
            raw = feedforward + cfg.speed_kp * error + cfg.speed_ki * self._integral
            accel = min(max(raw, lo), hi)
        self._accel = accel
        steer = pure_pursuit_steer(ego, path, veh, cfg, foot)
        return Control(accel=accel, steer=steer, speed_target=v_ref)
