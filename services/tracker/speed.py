"""`plan_speed`: the local path to a speed profile (curvature, stops, fallback, static conflicts, and
the choice among candidate profiles against the dynamic obstacles). Pure."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from common.model import EgoState, FrenetObstacle, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.conflicts import (
    _Conflicts,
    _Mover,
)
from services.tracker.control import project
from services.tracker.keep_out import keep_out
from services.tracker.profile import (
    SpeedDecision,
    SpeedProfile,
    _backward,
    _Candidate,
    _profile,
    _sample,
    _stop,
    _Timeline,
    _Track,
)
from services.tracker.stops import first_static_hit


def _cost(tl: _Timeline, cruise: float, config: TrackerConfig) -> float:
    """Lost time against cruising over the horizon + comfort_weight·∫a² dt [s] (the MPQP cost, sampled)."""
    horizon = float(tl.tau[-1])
    progress = float(tl.s[-1] - tl.s[0])
    accel = np.diff(tl.v) / config.speed_profile_dt
    return horizon - progress / cruise + config.comfort_weight * float(np.sum(accel**2) * config.speed_profile_dt)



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
    pace: float | None = None,
    keeping_out: str | None = None,
    fallback_rest: float | None = None,
) -> SpeedProfile:
    """Speed profile along `path` from the ego at s = ego_s.

    `pace` [m/s]: the speed wished for instead of cruise (a goal's time window sets it, above or below
    cruise); with a car following the ego (`_Conflicts.follows`), never below that car's speed up to cruise.

    `yielding_to` holds the ids the ego decided earlier to let go first: while such an obstacle
    still crosses the path's band ahead, the ego keeps stopping before it instead of re-weighing
    "go first" (a decision that flips between cycles lets the ego creep into the conflict);
    for the ids in `passing` (the ego decided to go first) only a real overlap (no
    time-gap margin, half the lateral clearance) makes it yield. `stop_lines` holds, per id yielded to, where the ego
    committed earlier to stop [m]: the stop never moves past it while the yield lasts, since the
    path's conflict band starts wherever the path leaves the lane, which moves on as the ego
    creeps; a yielded-to obstacle also counts as conflicting within a band widened by
    yield_lateral_hysteresis.

    Static limits: v ≤ min(cruise, max_speed, √(lat_accel_max/|κ|)) (from above cruise or a
    curve's bound, slowing to it at comfort_decel); rest at stop_s − stop_margin when a blocked corridor or a BLOCKED
    path (`stop_point`) ends the path at stop_s, and stop_margin short of the first knot where the
    ego's footprint on the path would touch one of the `static` obstacles (`first_static_hit`);
    a BLOCKED path without a stop_s rests stop_margin before its end; on a FALLBACK path
    v ≤ fallback_speed_factor·cruise and rest where comfort_decel brings the ego to rest, or, with `fallback_rest`
    [m] (the minimal-risk stop's: out of an oncoming car's band), v ≤ the ego's speed and rest there (a fallback is
    the last path, not a plan: it is followed only to stop on it). A backward pass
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
    profile), "go after by slowing" (cruise scaled by each `yield_speed_fractions`, or the speed
    of a car going the ego's way that is follow_headway ahead), "stop before where the obstacle
    crosses" and "stop before the stretch of its band where the conflict lies"
    (`_Conflicts.band_start`). A candidate is feasible when no sample in time has the
    obstacle within half-lengths (+ time_gap·closing speed, ahead of the ego) along s and within
    half-widths + lateral_clearance (+ time_gap·its speed towards the path, for a crosser) across; the
    margin counts only the closing speed of an obstacle ahead, since one pulling away or behind is not
    the ego's to avoid. Cost: lost time + comfort.
    With no feasible candidate the earliest stop is taken. Predictions are (t, s, d) rows with t
    counted from now [s]; an obstacle without one moves at its (ṡ, ḋ) for `horizon`.

    Keep-out: a yield to a car that keeps to one side of the path (`_Conflicts.side_bounds`: one coming up
    the next lane) by a stop that the ego cannot make before the path enters that car's band (a swerve round
    a parked car into its lane) is made in the ego's lane instead: the profile is planned again on
    the path held out of the band (`keep_out.held_out`), which `held_path` carries for the controller to follow,
    and its static check stops the ego short of what the swerve went round. Taken only when the ego can
    still stop at max_decel before that. `keeping_out`, the car held out of last cycle (`held_for`), is held
    out again while it has still to come alongside the ego, whatever the decision: a yield that turns into
    "go first" as the ego comes to rest must not take it back into the car's band as the car passes.
    """
    config = config or TrackerConfig()
    profile = _plan_on(path, status, ego, ego_s, cruise_speed, vehicle, stop_s, dynamic, config, yielding_to, passing,
                       stop_lines, static, pace, fallback_rest)
    held = keep_out(path, profile, ego, ego_s, vehicle, dynamic, static, config, yielding_to, passing, keeping_out)
    if held is None:
        return profile
    path_held, car = held
    again = _plan_on(path_held, status, ego, ego_s, cruise_speed, vehicle, stop_s, dynamic, config, yielding_to,
                     passing, stop_lines, static, pace, fallback_rest)
    if again.decision is not SpeedDecision.YIELD:  # a yield to another car on the held path is kept as it is
        again = replace(again, decision=SpeedDecision.YIELD, obstacle_id=car,
                        stop_line=profile.stop_line if profile.obstacle_id == car else None)
    return replace(again, held_path=path_held, held_for=car)



def _plan_on(
    path: Path,
    status: PathStatus,
    ego: EgoState,
    ego_s: float,
    cruise_speed: float,
    vehicle: Vehicle,
    stop_s: float | None,
    dynamic: Sequence[FrenetObstacle],
    config: TrackerConfig,
    yielding_to: frozenset[str],
    passing: frozenset[str],
    stop_lines: Mapping[str, float] | None,
    static: Sequence[FrenetObstacle],
    pace: float | None,
    fallback_rest: float | None = None,
) -> SpeedProfile:
    """`plan_speed` without the keep-out rule."""
    if len(path.s) < 2:
        raise ValueError("a path needs at least two knots")
    track = _Track.of(path, ego_s)
    v0 = max(float(ego.speed), 0.0)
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
        ego_offset=project(path, ego.x, ego.y).offset,
    )
    cruise = min(cruise_speed, vehicle.max_speed)
    if pace is not None:
        # with a car following, the pace does not take the ego below the follower's speed (up to cruise): a
        # car behind that does not brake for it (recorded traffic) would run into it
        cruise = min(max(pace, min(checks.follower_speed(), cruise)), vehicle.max_speed)
    if status is PathStatus.FALLBACK:
        # slowed to a fraction of cruise, or, braking to the minimal-risk stop's rest, never sped up: its way out of
        # a band is the one braked from the ego's speed (slowing first would leave it in the band when the car comes)
        cruise = cruise * config.fallback_speed_factor if fallback_rest is None else min(cruise, v0)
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
        comfortable = float(track.s_of(track.l_ego + v0**2 / (2.0 * config.comfort_decel)))
        stops.append(comfortable if fallback_rest is None else fallback_rest + config.stop_margin)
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
    static_id = hit.obstacle_id if hit is not None and decision is SpeedDecision.OBSTRUCTED else None

    nominal = _profile(envelope, track, v0, vehicle, rest)

    lines: dict[int, float] = {}  # id(candidate) → the yield's stop line it aims at, before snapping to a knot

    def result(c: _Candidate, decision: SpeedDecision, obstacle_id: str | None, cost: float,
               clear: bool = True) -> SpeedProfile:
        return SpeedProfile(
            s=track.s.copy(), l=track.l, v=c.v, t=c.t, accel=c.accel, decision=decision,
            stop_s=c.stop_s, obstacle_id=obstacle_id, cost=cost, stop_line=lines.get(id(c), c.stop_s), clear=clear,
            emergency=bool(np.any(c.accel[max(track.k0 - 1, 0):] < -vehicle.max_decel - 1e-6)),
        )

    for m in checks.movers:
        # a car going the ego's way does not clear a stop line ahead of it: the ego goes after it by
        # slowing, re-weighed every cycle, and a committed stop behind it would halt the ego for good
        entry = checks.entry(m) if m.id in yielding_to and not m.along else None
        if entry is not None:
            line = entry - config.stop_margin
            if stop_lines and m.id in stop_lines:
                line = min(line, stop_lines[m.id])
            st = _stop(track, line, v0, vehicle, config)
            held = _profile(np.minimum(envelope, st.envelope), track, v0, vehicle,
                            st.s if rest is None else min(rest, st.s))
            lines[id(held)] = line
            held_tl = _sample(held, track, tau)
            # a stop inside the conflict (the ego already in the band) is no refuge: re-weigh then
            if checks.first(held_tl) is None:
                return result(held, SpeedDecision.YIELD, m.id, _cost(held_tl, cruise, config))

    nominal_tl = _sample(nominal, track, tau)
    nominal_cost = _cost(nominal_tl, cruise, config)
    conflict = checks.first(nominal_tl)
    if conflict is None:
        # crossing at the bound of an uncommitted ego: a PASS stays a PASS (and its looser bound
        # holds) while the obstacle crosses there, instead of lapsing into CRUISE for one cycle
        strict = replace(checks, passing=frozenset())
        crossing = next((m.id for m in checks.movers if strict.entry(m) is not None), None)
        if crossing is not None and decision in (SpeedDecision.CRUISE, SpeedDecision.CURVE_LIMITED):
            return result(nominal, SpeedDecision.PASS, crossing, nominal_cost)
        return result(nominal, decision, static_id, nominal_cost)

    # Go after the obstacle: slow down comfortably to a fraction of cruise, or stop before it crosses.
    candidates: list[_Candidate] = []
    # behind a car going the ego's way (a cut-in, a slower car the path closes on), its speed: follow it,
    # once it is follow_headway ahead (at its speed the gap would stay as short as it is)
    half_ego = 0.5 * vehicle.length
    follow = [float(m.s_dot[0]) for m in checks.movers
              if m.along and 0.0 < float(m.s_dot[0]) < cruise
              and float(m.s[0]) - m.half_length - half_ego - track.s_ego >= config.follow_headway * float(m.s_dot[0])]
    for v_slow in [f * cruise for f in config.yield_speed_fractions] + follow:
        slow = np.minimum(envelope, np.maximum(v_slow, ramp))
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
        lines[id(stop_candidates[-1])] = entry - config.stop_margin
    band = checks.band_start(*conflict)
    if band is not None:
        st = _stop(track, band - config.stop_margin, v0, vehicle, config)
        s_rest = st.s if rest is None else min(rest, st.s)
        candidates.append(_profile(np.minimum(envelope, st.envelope), track, v0, vehicle, s_rest))
        lines[id(candidates[-1])] = band - config.stop_margin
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
        # the footprints stay apart on the nominal profile by the bound that holds a commitment
        # to go first (`_Conflicts.lateral_limit`), go first instead.
        apart = replace(checks, passing=checks.passing | {conflict[1].id})
        if apart.first(nominal_tl) is None:
            return result(nominal, SpeedDecision.PASS, conflict[1].id, nominal_cost)
    if best is None:
        chosen = min(stop_candidates, key=lambda c: c.stop_s if c.stop_s is not None else math.inf)
        return result(chosen, SpeedDecision.YIELD, conflict[1].id, _cost(_sample(chosen, track, tau), cruise, config),
                      clear=False)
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
        self.keeping_out: str | None = None  # the car the path was last held out of the band of

    def plan(self, path: Path, status: PathStatus, ego: EgoState, ego_s: float, cruise_speed: float,
             stop_s: float | None, dynamic: Sequence[FrenetObstacle],
             static: Sequence[FrenetObstacle] = (), pace: float | None = None,
             fallback_rest: float | None = None) -> SpeedProfile:
        profile = plan_speed(path, status, ego, ego_s, cruise_speed, self.vehicle, stop_s, dynamic, self.config,
                             self.yielding_to, self.passing, self.stop_lines, static, pace, self.keeping_out,
                             fallback_rest)
        self.keeping_out = profile.held_for
        seen = {o.id for o in dynamic}
        passed = profile.obstacle_id if profile.decision is SpeedDecision.PASS else None
        self.passing = frozenset() if passed is None else frozenset({passed})
        kept = {i for i in self.yielding_to if i in seen}
        if profile.decision is SpeedDecision.YIELD and profile.obstacle_id is not None:
            kept.add(profile.obstacle_id)
        elif passed is not None:
            # it goes first now: a yield still held would be taken up again next cycle (its stop
            # checked against the looser bound of going first), flipping the decision every cycle
            kept.discard(passed)
        elif profile.obstacle_id not in kept:
            kept = set()  # the obstacle it yielded to no longer crosses the path ahead
        self.yielding_to = frozenset(kept)
        if profile.decision is SpeedDecision.YIELD and profile.obstacle_id in kept and profile.stop_line is not None:
            # the line aimed at, not the knot the profile rests at: the knots move on with the ego every
            # cycle, and the rest point (the last knot before the line) would walk the line back each time
            line = self.stop_lines.get(profile.obstacle_id, math.inf)
            self.stop_lines = {profile.obstacle_id: min(line, profile.stop_line)}
        self.stop_lines = {i: s for i, s in self.stop_lines.items() if i in kept}
        return profile

