"""The minimal-risk stop: where the car comes to rest when its paths stop coming (a dead optimizer, a missed
deadline, an overload). Pure.

Stopping where it is may leave the car inside the band an oncoming or crossing car is about to pass through (on its
passing line beside a parked car, say). So the stop is chosen along the last valid path, among the places where, at
rest, none of the moving obstacles' predictions touches the car within the rest horizon (the check of
`_Conflicts.entry`, knot by knot: "clear"), before anything static the path runs into and before the path's own stop:
the comfortable stop where it is clear and no band lies before it (CLEAR); else the last clear place before the first
band, if the car can still stop there with max_decel (SHORT: it does not enter a band it is not in); else the first
clear place past the bands it is in or cannot stop short of whose way there, braking to rest, meets no mover by the
conflict checks of the speed planner (LEAVE); and only where none of these exists, however hard the car brakes, a
stop in place (IN_PLACE). The predictions are the last ones the tracker had, moved on by the
time since (`elapsed`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from common.model import Array, EgoState, FrenetObstacle, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.conflicts import _Conflicts, _Mover
from services.tracker.control import project
from services.tracker.profile import SpeedProfile, _Candidate, _profile, _sample, _Track
from services.tracker.speed import plan_speed
from services.tracker.stops import first_static_hit

_LEAVE_TRIES = 8  # clear knots past the bands tried for a way out that meets no mover [-]


class RestKind(StrEnum):
    """What the minimal-risk stop does."""

    CLEAR = "clear"  # the stop the car would make anyway rests outside every band, and meets none on its way
    SHORT = "short"  # rests before the first band, braking harder than comfort if it must
    LEAVE = "leave"  # drives on along the path to rest past the bands it is in or cannot stop short of
    IN_PLACE = "in place"  # no reachable rest point is clear of them: it stops where it is


@dataclass(frozen=True)
class MinimalRiskStop:
    """Where to rest [m, along the path's s] and why; `near` the ids of the movers whose bands the stop keeps
    clear of (those that would touch the car at rest somewhere between it and its comfortable stop), `decel` the
    braking it needs [m/s²]."""

    kind: RestKind
    s: float
    decel: float
    near: tuple[str, ...] = ()


def moved_on(obstacle: FrenetObstacle, elapsed: float) -> FrenetObstacle:
    """The obstacle `elapsed` [s] after its prediction was made: its prediction's times counted from now, its
    position (where it has none) moved on at its (ṡ, ḋ)."""
    if elapsed <= 0.0:
        return obstacle
    if obstacle.prediction is not None and len(obstacle.prediction):
        pred = np.asarray(obstacle.prediction, dtype=float).copy()
        pred[:, 0] -= elapsed
        return replace(obstacle, prediction=pred)
    return replace(obstacle, s=obstacle.s + obstacle.vs * elapsed, d=obstacle.d + obstacle.vd * elapsed,
                   outline=obstacle.outline + np.array([obstacle.vs, obstacle.vd]) * elapsed)


def resting_conflicts(path: Path, track: _Track, movers: Sequence[_Mover], checks: _Conflicts) -> Array:
    """Per knot ahead of the ego (from `track.k0`), whether the ego at rest there is touched by a mover within the
    rest horizon, its band widened by `rest_lateral_margin` (a follower of the ego's excepted: `_Conflicts.follows`);
    bool (n − k0, movers)."""
    k = np.arange(track.k0, len(track.s))
    hits = np.zeros((k.size, len(movers)), dtype=bool)
    tau = checks.rest_tau()
    for j, m in enumerate(movers):
        valid, so, do, sdo = m.at(tau)
        if not valid.any() or checks.follows(m, so[valid][0], do[valid][0], sdo[valid][0]):
            continue
        so, do = so[valid], do[valid]
        limit = checks.lateral_limit(m) + checks.config.rest_lateral_margin
        lateral = np.abs(np.asarray(path.d, dtype=float)[k][:, None] - do[None, :]) < limit
        along = np.abs(so[None, :] - track.s[k][:, None]) < m.half_length + checks.ego_half_length
        hits[:, j] = (lateral & along).any(axis=1)
    return hits


def minimal_risk_stop(path: Path, ego: EgoState, vehicle: Vehicle, config: TrackerConfig,
                      dynamic: Sequence[FrenetObstacle] = (), static: Sequence[FrenetObstacle] = (),
                      elapsed: float = 0.0, stop_s: float | None = None) -> MinimalRiskStop:
    """The minimal-risk stop on `path` for the ego (see the module docstring); `dynamic`/`static` the last obstacles
    the tracker had, their predictions `elapsed` [s] old; `stop_s` the path's own stop [m] (a blocked corridor, a
    FALLBACK's end), rested stop_margin before like every stop."""
    ego_s = project(path, ego.x, ego.y).s
    track = _Track.of(path, ego_s)
    v0 = max(float(ego.speed), 0.0)

    def reach(decel: float) -> float:
        """s where braking at `decel` [m/s²] from now comes to rest [m]."""
        return float(track.s_of(track.l_ego + v0 * v0 / (2.0 * decel)))

    earliest, comfortable = reach(vehicle.max_decel), reach(min(config.comfort_decel, vehicle.max_decel))
    # the rest point may lie no further than stop_margin before anything the path runs into, and the path's end
    limit = float(track.s[-1]) - config.stop_margin
    hit = first_static_hit(path, track, static, vehicle.length, vehicle.width, config.static_margin)
    for end in (None if hit is None else hit.s, stop_s):
        if end is not None:
            limit = min(limit, end - config.stop_margin)
    movers = tuple(_Mover.of(moved_on(o, elapsed), config) for o in dynamic)
    checks = _Conflicts(path=path, track=track, movers=movers, tau=np.zeros(1), ego_half_length=0.5 * vehicle.length,
                        ego_half_width=0.5 * vehicle.width, config=config, ego_offset=project(path, ego.x, ego.y).offset)
    hits = resting_conflicts(path, track, movers, checks)
    s_ahead = track.s[track.k0 :]
    # clear: no mover touches the car at rest there; with room to rest up to half a stop margin further on (short
    # of a band) or sooner (past one), where the controller may bring it to rest instead
    clear: NDArray[np.bool_] = np.logical_not(hits.any(axis=1))
    spread = max(round(0.5 * config.stop_margin / max(float(np.median(np.diff(track.s))), 1e-9)), 0)
    room_on, room_back = clear.copy(), clear.copy()
    for i in range(1, spread + 1):
        room_on[:-i] &= clear[i:]
        room_back[i:] &= clear[:-i]
    comfort_stop = min(comfortable, limit)

    def need(s: float) -> float:
        room = float(track.l_of(s)) - track.l_ego
        return min(v0 * v0 / (2.0 * room), vehicle.max_decel) if room > 1e-9 else vehicle.max_decel

    # the knots up to the comfortable stop (the last at or before it), and who touches the car at rest on them
    upto = np.flatnonzero(s_ahead <= comfort_stop + 1e-9)
    ends = int(upto[-1]) + 1 if upto.size else 1
    near = tuple(movers[j].id for j in np.flatnonzero(hits[:ends].any(axis=0)))
    if not near:
        return MinimalRiskStop(RestKind.CLEAR, comfort_stop, need(comfort_stop))
    reachable = (s_ahead >= earliest - 1e-9) & (s_ahead <= limit + 1e-9)
    band = int(np.flatnonzero(~clear)[0])  # the first knot in a band
    short = np.flatnonzero(reachable[:band] & room_on[:band])
    if short.size:  # the last clear knot before it, braking as hard as that needs: every knot on the way is clear
        s = float(s_ahead[short[-1]])
        return MinimalRiskStop(RestKind.SHORT, s, need(s), near)
    # on past the bands, to the first clear knot there whose way meets no mover: at the ego's speed to where comfort
    # braking rests it there (out of the bands soonest; `rest_profile`)
    for k in np.flatnonzero(reachable & room_back & (np.arange(len(s_ahead)) > band))[:_LEAVE_TRIES]:
        s = float(s_ahead[k])
        leave = MinimalRiskStop(RestKind.LEAVE, s, need(s), near)
        tl = _sample(_rest_candidate(path, ego, vehicle, config, leave, static, track), track, checks.rest_tau())
        if replace(checks, movers=movers).first(tl) is None:
            return leave
    return MinimalRiskStop(RestKind.IN_PLACE, max(min(earliest, limit), ego_s), vehicle.max_decel, near)


def _rest_candidate(path: Path, ego: EgoState, vehicle: Vehicle, config: TrackerConfig, stop: MinimalRiskStop,
                    static: Sequence[FrenetObstacle], track: _Track) -> _Candidate:
    """The rest profile of `stop` as a candidate with its timeline nodes (`profile._profile`)."""
    profile = rest_profile(path, ego, vehicle, config, stop, static)
    return _profile(profile.v.copy(), track, max(float(ego.speed), 0.0), vehicle, profile.stop_s)


def rest_profile(path: Path, ego: EgoState, vehicle: Vehicle, config: TrackerConfig, stop: MinimalRiskStop,
                 static: Sequence[FrenetObstacle] = ()) -> SpeedProfile:
    """A speed profile along `path` that never speeds up and comes to rest at the stop's s: the ego's speed kept to
    where comfort braking rests it there (beyond comfort where it must, up to max_decel, as every stop does)."""
    ego_s = project(path, ego.x, ego.y).s
    return plan_speed(path, PathStatus.BLOCKED, ego, ego_s, max(float(ego.speed), 1e-3), vehicle,
                      stop.s + config.stop_margin, (), config, static=static)
