"""Speed profiles along the local path: the result type, the path's arc length, stops, and the
forward/backward passes every candidate profile is made of. Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from common.model import Array, Path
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
    stop_line: float | None = None  # a yield's stop line before snapping to a knot (else stop_s) [m]
    # the path to follow instead of the one planned on: it, held out of the lane of the car yielded to
    # (`plan_speed`, keep-out); None: the path given
    held_path: Path | None = None
    held_for: str | None = None  # the car held_path keeps the ego out of the band of
    clear: bool = True  # the profile clears the dynamic obstacles' predictions; False: a YIELD's earliest stop, none did
    # it brakes beyond max_decel ahead of the ego, within the car's physical limit (`Vehicle.brake_limit`): a stop
    # that max_decel cannot make short of its line (`_stop`); the controller brakes up to that limit only then
    emergency: bool = False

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


def _accel(v: Array, l: Array) -> Array:
    return np.r_[(v[1:] ** 2 - v[:-1] ** 2) / (2.0 * np.diff(l)), 0.0]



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
    interpolated. Braking is comfort_decel where that suffices, up to max_decel where it must, and up to the car's
    physical limit (`Vehicle.brake_limit`, the physical envelope beside the normal one) only where max_decel would
    overrun the stop; if even that cannot stop in time, the stop moves to the nearest knot it can reach.
    """
    limit = vehicle.brake_limit
    k = int(np.searchsorted(track.s, s_stop, side="right")) - 1
    l_stop = float(track.l[k]) if k >= 0 else float(track.l_of(s_stop))
    if float(track.l_of(s_stop)) <= track.l_ego and v0**2 / (2.0 * vehicle.max_decel) <= config.stop_margin:
        # The ego is at or past the stop already (it held there, or overshot it) and slow enough to
        # rest within the margin: rest now. Moving the stop to the next knot instead would creep,
        # since the knots move on with the ego. Faster, it rests where max_decel brings it to rest,
        # below, which is where the conflict checks must see it.
        return _Stop(envelope=np.zeros_like(track.l), s=track.s_ego)
    if v0 > 0.0 and (l_stop <= track.l_ego or v0**2 / (2.0 * (l_stop - track.l_ego)) > limit):
        earliest = track.l_ego + v0**2 / (2.0 * limit)
        k = int(np.searchsorted(track.l, earliest - 1e-9, side="left"))
        l_stop = float(track.l[k]) if k < len(track.l) else earliest
    dist = l_stop - track.l_ego
    need = v0**2 / (2.0 * dist) if dist > 0.0 else 0.0
    decel = min(max(need, config.comfort_decel), limit)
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
        a0 = min(max(a0, -vehicle.brake_limit), vehicle.max_accel)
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

