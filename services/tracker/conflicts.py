"""Speed-time conflicts with the dynamic obstacles' predictions: the checks a candidate speed profile
must pass (after MPQP, Añon et al. 2024). Pure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.model import Array, FrenetObstacle, ObstacleKind, Path
from services.tracker.config import TrackerConfig
from services.tracker.profile import (
    _Timeline,
    _Track,
)


# -- dynamic obstacles ------------------------------------------------------------------------
@dataclass(frozen=True)
class _Mover:
    """A dynamic obstacle's predicted centre (t, s, d, ṡ, ḋ) and its half extents in s and d [m];
    `along`: a vehicle going the ego's way (`FrenetObstacle.goes_along`)."""

    id: str
    t: Array
    s: Array
    d: Array
    s_dot: Array
    d_dot: Array
    half_length: float
    half_width: float
    along: bool = False

    @classmethod
    def of(cls, o: FrenetObstacle, config: TrackerConfig) -> _Mover:
        shape = next((a for a in (o.footprint, o.outline, o.points) if a is not None and len(a)), None)
        half_l, half_w = (0.0, 0.0) if shape is None else tuple(0.5 * float(x) for x in np.ptp(shape, axis=0))
        if o.kind is ObstacleKind.VEHICLE and half_w > half_l:
            # a car across the path: along s it counts its whole extent across, as it may be turning
            # towards the ego (a constant-velocity prediction does not turn), and beyond a bend of the
            # path its Frenet image is squeezed along s (all of it projects onto the bend)
            half_l = 2.0 * half_w
        if o.prediction is not None and len(o.prediction) > 0:
            p = np.asarray(o.prediction, dtype=float)
            t, s, d = p[:, 0], p[:, 1], p[:, 2]
            many = len(t) > 1
            s_dot = np.gradient(s, t) if many else np.full(1, o.vs)
            d_dot = np.gradient(d, t) if many else np.zeros(1)
        else:
            t = np.arange(0.0, config.horizon + 0.5 * config.speed_profile_dt, config.speed_profile_dt)
            s, d, s_dot, d_dot = o.s + o.vs * t, o.d + o.vd * t, np.full_like(t, o.vs), np.full_like(t, o.vd)
        return cls(id=o.id, t=t, s=s, d=d, s_dot=s_dot, d_dot=d_dot, half_length=half_l, half_width=half_w,
                   along=o.goes_along)

    def d_dot_at(self, tau: Array) -> Array:
        """ḋ [m/s] at the times τ; 0 past the prediction's end (`at` holds its last d there)."""
        if len(self.t) < 2:
            return np.zeros_like(tau)
        return np.where(tau > self.t[-1], 0.0, np.interp(tau, self.t, self.d_dot))

    def at(self, tau: Array) -> tuple[NDArray[np.bool_], Array, Array, Array]:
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
    ego_offset: float = 0.0  # the ego's offset to the left of the path at s_ego [m]: a fallback path it drifted from

    def d_path(self, s: Array) -> Array:
        return np.interp(s, self.path.s, self.path.d)

    def rest_tau(self) -> Array:
        """The check's times from now to rest_horizon, speed_profile_dt apart [s]."""
        dt = self.config.speed_profile_dt
        return np.arange(0.0, self.config.rest_horizon + 0.5 * dt, dt)

    def d_ego(self) -> float:
        """The ego's d now [m]: the path's at s_ego plus the ego's offset from it."""
        return float(self.d_path(np.array([self.track.s_ego]))[0]) + self.ego_offset

    def lateral_limit(self, m: _Mover) -> float:
        # hysteresis both ways, so that noise in a prediction does not flip the decision between
        # cycles: the one yielded to must clear a wider band before the ego stops yielding; the one
        # the ego goes first of keeps only half the clearance (its perceived d is noisy), the
        # same bound that let the ego go first when yielding would have braked hard
        clearance = self.config.lateral_clearance
        if m.id in self.passing:
            clearance *= 0.5
        if m.id in self.yielding:
            clearance += self.config.yield_lateral_hysteresis
        return self.ego_half_width + m.half_width + clearance

    def side_bounds(self, m: _Mover) -> tuple[float, float] | None:
        """(d_lo, d_hi) [m]: the path within these stays out of m's lateral band (`lateral_limit`) for as long as
        m is predicted (to rest_horizon), when m keeps to one side of the ego, its body clear of the ego's across
        all along (a car in the next lane); None when it does not (a crosser, a car in the ego's lane). A bound
        never lies beyond the ego's own d (`d_ego`): it stops the ego moving on into the band, it never moves
        the ego sideways."""
        valid, _, d, _ = m.at(self.rest_tau())
        if not valid.any():
            return None
        d = d[valid]
        d_ego = self.d_ego()
        apart = self.ego_half_width + m.half_width
        limit = self.lateral_limit(m)
        if float(d.min()) - apart >= d_ego:
            return (-np.inf, max(float(d.min()) - limit, d_ego))
        if float(d.max()) + apart <= d_ego:
            return (min(float(d.max()) + limit, d_ego), np.inf)
        return None

    def comes_alongside(self, m: _Mover) -> bool:
        """m's body is alongside the ego's where it stands now (half-lengths), now or later in its prediction
        (to rest_horizon): it has not yet passed the ego standing here."""
        valid, s, _, _ = m.at(self.rest_tau())
        return bool(np.any(valid & (np.abs(s - self.track.s_ego) < m.half_length + self.ego_half_length)))

    def follows(self, m: _Mover, s: float, d: float, s_dot: float) -> bool:
        """m, at (s, d) with ṡ now, follows the ego: its centre behind the ego's, coming the same way,
        its body across from the ego's where the ego is (`d_ego`; half-widths, no clearance), now or where its
        prediction ends. Not the ego's to stop for:
        braking for one that closes in only brings it closer. One behind in the next lane, or the lane
        the ego is moving into, is the ego's to let by before it moves over."""
        s_ego, d_ego = self.track.s_ego, self.d_ego()
        # a car merging in behind the ego (where its prediction ends) follows it as well
        across = min(abs(d_ego - d), abs(d_ego - float(m.d[-1])))
        return s < s_ego and s_dot >= 0.0 and across < self.ego_half_width + m.half_width

    def follower_speed(self) -> float:
        """The highest ṡ now of the movers that `follows` the ego [m/s], 0 when none does."""
        speed = 0.0
        for m in self.movers:
            valid, s, d, s_dot = m.at(self.tau[:1])
            if valid[0] and self.follows(m, s[0], d[0], s_dot[0]):
                speed = max(speed, float(s_dot[0]))
        return speed

    def first(self, ego: _Timeline) -> tuple[float, _Mover] | None:
        """Earliest conflict of the ego's timeline with a mover: the ego's s there [m] and the mover, or None.

        The timeline is checked on past its end (the horizon) with the ego braking at comfort_decel
        to rest, until rest_horizon: a candidate must leave the ego a safe stop, so that one that
        ends just short of a conflict the predictions still hold (a crawl into the oncoming car's
        band, a rest inside it) is not taken for free.
        """
        tl = self._with_tail(ego)
        best: tuple[int, _Mover] | None = None
        d_path = self.d_path(tl.s)
        for m in self.movers:
            valid, so, do, sdo = m.at(tl.tau)
            half = m.half_length + self.ego_half_length
            if valid[0] and self.follows(m, so[0], do[0], sdo[0]):
                continue
            gap = so - tl.s
            closing = np.maximum(tl.v - sdo, 0.0)
            # once committed to go first, only a real overlap (no time-gap margin, half the lateral
            # clearance) revokes it
            margin = 0.0 if m.id in self.passing else self.config.time_gap
            offset = np.abs(d_path - do)
            # a crosser closing in on the path sideways is in the way time_gap before it gets there; each
            # margin on its own axis (the ego nearing the crossing point along s, the crosser nearing the
            # path across), or a stop short of a crossing would conflict with the crosser still far off
            toward = np.maximum(np.sign(d_path - do) * m.d_dot_at(tl.tau), 0.0)
            limit = self.lateral_limit(m)
            overlap_s = (gap > -half) & (gap < half)
            hit = valid & (
                ((offset < limit) & (gap > -half) & (gap < half + margin * closing))
                | ((offset < limit + margin * toward) & overlap_s)
            )
            idx = np.flatnonzero(hit)
            if idx.size and (best is None or idx[0] < best[0]):
                best = (int(idx[0]), m)
        return None if best is None else (float(tl.s[best[0]]), best[1])

    def _with_tail(self, ego: _Timeline) -> _Timeline:
        dt, decel = self.config.speed_profile_dt, self.config.comfort_decel
        n = round(max(self.config.rest_horizon - float(ego.tau[-1]), 0.0) / dt)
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
        None if m never comes there (or comes from behind, or `follows` the ego).

        The ego at rest at s conflicts with m when |s_m − s| < the half-lengths while
        |d_path(s) − d_m| < the lateral limit, so the conflict is computed on the path: for an
        obstacle moving along the road (an oncoming car) it starts where the path enters the
        obstacle's lateral band, taken back to the knot before, not where the obstacle is when the
        horizon ends.
        """
        tr = self.track
        half = m.half_length + self.ego_half_length
        tau = self.rest_tau()
        valid, so, do, sdo = m.at(tau)
        if not valid.any() or so[valid][0] + half <= tr.s_ego or self.follows(m, so[valid][0], do[valid][0],
                                                                               sdo[valid][0]):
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

