"""The tracker across cycles: the newest path and its speed profile, and the command of every
control tick — including the stop commanded when there is no path to follow, the newest one is stale, or
it was planned from a perception frame too old: on a stale path the minimal-risk stop along it
(`minimal_risk.py`: out of the bands of oncoming and crossing cars where the car can still get out of them),
else in place. Pure, clock injected.

The node (services/tracker/node.py, monotonic clock, a timer tick) and the in-process closed loop
(composition/closed_loop.py, simulated clock) both run `TrackerCycle`, so a rule tested in one holds
in the other.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Generic, TypeVar

from common.model import EgoState, FrenetObstacle, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.control import Controller, project, pure_pursuit_steer
from services.tracker.minimal_risk import MinimalRiskStop, RestKind, minimal_risk_stop, rest_profile
from services.tracker.profile import SpeedDecision, SpeedProfile
from services.tracker.speed import SpeedPlanner

STALE_AFTER = 0.25
"""Default: the path is stale, and the car commanded to stop, when the newest is older than this [s]."""
MAX_FRAME_AGE = 0.5
"""Default: the path is stale, and the car commanded to stop, once the perception frame it was planned from is
older than this [s] — also when paths keep coming, each planned from a frame the pipeline took too long over."""



def stale_limit(frame_period: float, stale_after: float = STALE_AFTER) -> float:
    """The stale limit [s] of a lockstep tracker (in process, or under the sim clock): `stale_after` past the next
    frame's due time, so a path that came for every frame is never stale, at any perception rate."""
    return stale_after + frame_period


EMERGENCY = "emergency stop"
"""In a command's reason: its profile brakes beyond max_decel, up to the car's physical limit (`SpeedProfile.emergency`)."""

_NOTABLE = (SpeedDecision.STOP, SpeedDecision.OBSTRUCTED, SpeedDecision.YIELD, SpeedDecision.FALLBACK)


class StopReason(StrEnum):
    """Why a tick commands a stop instead of following the profile."""

    NO_PATH = "no path"
    STALE_PATH = "stale path"
    OLD_FRAME = "path of an old perception frame"
    NO_STATE = "no vehicle state"
    NO_PROFILE = "no speed profile"


@dataclass(frozen=True)
class TrackerCommand:
    """One tick's command: acceleration [m/s²], steering δ [rad], target speed [m/s]; `stop` when the car
    is to stand (a commanded stop, or a STOP/OBSTRUCTED profile at rest); `reason` a StopReason or a
    notable speed decision, else ""."""

    accel: float
    steer: float
    speed: float
    stop: bool
    reason: str


class TrackerCycle:
    """Speed planner and controller for one car, with the newest path and its profile."""

    def __init__(self, stale_after: float = STALE_AFTER, max_frame_age: float = MAX_FRAME_AGE):
        self.stale_after = stale_after  # [s]
        self.max_frame_age = max_frame_age  # [s]
        self.vehicle: Vehicle | None = None
        self.planner: SpeedPlanner | None = None
        self.controller: Controller | None = None
        self.path: Path | None = None
        self.path_time = -math.inf  # clock time of the newest path [s]
        self.frame_time = -math.inf  # clock time of the perception frame it was planned from [s]
        self.profile: SpeedProfile | None = None
        self.config: TrackerConfig | None = None
        self.last_steer = 0.0  # [rad]: a stop without a path to steer along holds the wheel where it was
        # what the last profile was planned with: the obstacles and the clock time, for a minimal-risk stop
        self.status: PathStatus | None = None
        self.stop_s: float | None = None
        self.dynamic: tuple[FrenetObstacle, ...] = ()
        self.static: tuple[FrenetObstacle, ...] = ()
        self.plan_time = -math.inf  # [s]
        self.rest: MinimalRiskStop | None = None  # the minimal-risk stop of this stale spell, once decided
        self.rest_profile: SpeedProfile | None = None

    def configure(self, vehicle: Vehicle, config: TrackerConfig) -> None:
        """The car's parameters (once: they never change within a run)."""
        self.vehicle, self.config = vehicle, config
        self.planner = SpeedPlanner(vehicle, config)
        self.controller = Controller(vehicle, config)

    def on_path(self, path: Path, now: float, frame_age: float = 0.0) -> None:
        """A new path at clock time `now` [s], planned from a perception frame `frame_age` [s] old by then (0:
        not known): its profile is planned by `plan` (none until then)."""
        self.path, self.path_time, self.profile = path, now, None
        self.frame_time = now - max(frame_age, 0.0)  # < 0: this host's clock behind the bridge's; counts as 0
        self.rest = self.rest_profile = None  # a path again: the stale spell is over

    def plan(self, status: PathStatus, stop_s: float | None, ego: EgoState, cruise_speed: float,
             dynamic: Sequence[FrenetObstacle], static: Sequence[FrenetObstacle],
             pace: float | None = None) -> SpeedProfile:
        """The newest path's speed profile from the ego's place on it (`pace`: see `plan_speed`)."""
        assert self.planner is not None and self.path is not None, "configure and on_path first"
        rest = None
        if status is PathStatus.FALLBACK and self.vehicle is not None and self.config is not None:
            # a FALLBACK (a missed deadline, a corridor out of reach) is only stopped on: where the minimal-risk stop
            # puts it, out of the oncoming and crossing cars' bands (a stop in place there is the comfortable one)
            mrm = minimal_risk_stop(self.path, ego, self.vehicle, self.config, dynamic, static, 0.0, stop_s)
            rest = mrm.s if mrm.kind in (RestKind.SHORT, RestKind.LEAVE) else None
        self.profile = self.planner.plan(self.path, status, ego, project(self.path, ego.x, ego.y).s, cruise_speed,
                                         stop_s, dynamic, static, pace, rest)
        self.status, self.stop_s, self.dynamic, self.static = status, stop_s, tuple(dynamic), tuple(static)
        self.plan_time = self.path_time
        return self.profile

    def stop_reason(self, ego: EgoState | None, now: float) -> StopReason | None:
        if self.path is None:
            return StopReason.NO_PATH
        if now - self.path_time > self.stale_after:
            return StopReason.STALE_PATH
        if now - self.frame_time > self.max_frame_age:
            return StopReason.OLD_FRAME
        if ego is None or self.controller is None:
            return StopReason.NO_STATE
        if self.profile is None:
            return StopReason.NO_PROFILE
        return None

    def _stop_steer(self, ego: EgoState | None) -> float:
        """The steering of a commanded stop [rad]: along the newest path (the one held out of a car's band when
        its profile held one) while there is one, so the car brakes on the line planned clear of the obstacles —
        a wheel held where it was runs the car off that line, into a parked car's margin or the next lane,
        within the metres a stop takes (9 m from 6 m/s at half max_decel); else where it was."""
        if self.path is not None and ego is not None and self.vehicle is not None and self.config is not None:
            held = self.profile.held_path if self.profile is not None else None
            self.last_steer = pure_pursuit_steer(ego, held or self.path, self.vehicle, self.config)
        return self.last_steer

    def minimal_risk(self, ego: EgoState, now: float) -> MinimalRiskStop | None:
        """The minimal-risk stop of this stale spell along the newest path (decided at its first tick, from the
        obstacles its profile was planned with, moved on to `now`), None without a path and profile to stop on."""
        if self.rest is None and self.path is not None and self.profile is not None and self.vehicle is not None \
                and self.config is not None:
            path = self.profile.held_path or self.path
            stop_s = self.stop_s if self.status in (PathStatus.BLOCKED, PathStatus.FALLBACK) else None
            self.rest = minimal_risk_stop(path, ego, self.vehicle, self.config, self.dynamic, self.static,
                                          now - self.plan_time, stop_s)
            if self.rest.kind is not RestKind.IN_PLACE:
                self.rest_profile = rest_profile(path, ego, self.vehicle, self.config, self.rest, self.static)
                if self.controller is not None:
                    self.controller.reset()  # no integrator carried into a stop the profile did not plan
        return self.rest

    def command(self, ego: EgoState | None, now: float, dt: float) -> TrackerCommand:
        """The command of the tick at `now` [s], dt [s] after the last."""
        reason = self.stop_reason(ego, now)
        if reason in (StopReason.STALE_PATH, StopReason.OLD_FRAME) and ego is not None:
            rest = self.minimal_risk(ego, now)
            if rest is not None and self.rest_profile is not None and self.controller is not None:
                # the minimal-risk stop: along the path, braking to rest where the bands are left (a commanded
                # stop all the same)
                assert self.path is not None and self.profile is not None
                # never speeding up on the way (the jerk bound would ramp a drive's acceleration down over ticks)
                control = self.controller.step(ego, self.profile.held_path or self.path, self.rest_profile, dt,
                                               ceiling=0.0)
                self.last_steer = control.steer
                return TrackerCommand(accel=control.accel, steer=control.steer, speed=control.speed_target, stop=True,
                                      reason=reason.value)
        if reason is not None:
            # half the car's braking (or the comfort deceleration's double before its params are known)
            decel = self.vehicle.max_decel if self.vehicle else 2.0 * TrackerConfig().comfort_decel
            if self.controller is not None:
                self.controller.reset()  # no integrator carried over a stop it did not command
            return TrackerCommand(accel=-0.5 * decel, steer=self._stop_steer(ego), speed=0.0, stop=True,
                                  reason=reason.value)
        assert ego is not None and self.controller is not None and self.path is not None and self.profile is not None
        control = self.controller.step(ego, self.profile.held_path or self.path, self.profile, dt)
        decision = self.profile.decision
        self.last_steer = control.steer
        why = decision.value if decision in _NOTABLE else ""
        if self.profile.emergency:  # flagged: braking in the physical envelope, beyond max_decel
            why = f"{why}, {EMERGENCY}" if why else EMERGENCY
        return TrackerCommand(
            accel=control.accel, steer=control.steer, speed=control.speed_target,
            stop=decision in (SpeedDecision.STOP, SpeedDecision.OBSTRUCTED) and control.speed_target <= 1e-3,
            reason=why,
        )


S = TypeVar("S")
P = TypeVar("P")
O = TypeVar("O")


@dataclass
class LockstepJoin(Generic[S, P, O]):
    """Under the sim clock the tracker answers each step's state exactly once: at once for a step without a
    perception frame, and at a frame step once that frame's path and obstacles are both in (they come on
    different keys, in either order) — the in-process order, path planned before the step's command."""

    cache: int = 16  # cycles of paths and obstacles kept
    pending: tuple[S, int | None] | None = None  # the state not answered yet, and the frame taken at its step
    paths: dict[int, P] = field(default_factory=dict)
    obstacles: dict[int, O] = field(default_factory=dict)

    def state(self, state: S, frame: int | None) -> None:
        self.pending = (state, frame)

    def path(self, cycle: int, path: P) -> None:
        self._keep(self.paths, cycle, path)

    def scene(self, cycle: int, obstacles: O) -> None:
        self._keep(self.obstacles, cycle, obstacles)

    def ready(self) -> tuple[S, tuple[P, O] | None] | None:
        """The state to answer now, with its frame's path and obstacles (None: no frame at its step); None
        when there is nothing to answer yet. Answered once: the state is taken."""
        if self.pending is None:
            return None
        state, frame = self.pending
        if frame is None:
            self.pending = None
            return state, None
        if frame not in self.paths or frame not in self.obstacles:
            return None
        self.pending = None
        return state, (self.paths[frame], self.obstacles[frame])

    def _keep(self, cache: dict[int, P] | dict[int, O], cycle: int, value: object) -> None:
        cache.pop(cycle, None)
        cache[cycle] = value  # type: ignore[assignment]
        while len(cache) > self.cache:
            cache.pop(next(iter(cache)))
