"""The bridge's timing rules, pure and clock-injected: the world stepped in real time (`RealTimeWorld`:
steps due, the start on a path-following command or the start timeout, the route's 1 Hz re-publish),
and the cadence of periodic jobs (`Cadence`: the MuSHR drive commands, perception frames and route).

The node reads the wall clock (`time.monotonic()`) and hands it in; nothing here sleeps or reads a clock,
so the rules are unit-tested with made-up times (tests/services/vehicle_bridge/test_cycle.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

MAX_LAG = 0.25  # [s] of simulated time the world may fall behind before it stops trying to catch up
LAG_WARNING_EVERY = 10.0  # [s] of wall time between two warnings that the world fell behind
ROUTE_PERIOD = 1.0  # [s] between two publications of the route


class Pacer:
    """Real-time pacing of a fixed-step world: step k is due at wall time base + (k − base_steps)·dt/scale.

    Falling behind by more than `max_lag` of simulated time (an overloaded or suspended process), the world
    runs one step and re-bases on the clock — slower than asked rather than a burst of catch-up steps.
    """

    def __init__(self, dt: float, scale: float, begin: float, max_lag: float = MAX_LAG):
        if dt <= 0.0 or scale <= 0.0:
            raise ValueError(f"dt and scale must be positive, got dt={dt}, scale={scale}")
        self.dt, self.scale, self.max_lag = dt, scale, max_lag
        self.base, self.base_steps = begin, 0  # wall time [s] at which step `base_steps` is due
        self.lags = 0  # times the world fell behind and was re-based

    def due(self, now: float, steps: int) -> int:
        """Steps to run at wall time `now` [s], `steps` having been run so far."""
        due = self.base_steps + int((now - self.base) * self.scale / self.dt) + 1 - steps
        if due * self.dt > self.max_lag:
            self.base, self.base_steps, due = now, steps, 1
            self.lags += 1
        return max(due, 0)

    def wake(self, steps: int) -> float:
        """Wall time [s] at which the step after `steps` is due."""
        return self.base + (steps - self.base_steps) * self.dt / self.scale


class Cadence:
    """A job every `period` [s] from `start`; after a stall (a whole period missed) the cadence restarts
    from the present rather than bursting to catch up."""

    def __init__(self, period: float, start: float):
        if period <= 0.0:
            raise ValueError(f"period must be positive, got {period}")
        self.period = period
        self.next = start  # wall time [s] the job is next due

    def due(self, now: float) -> bool:
        """Whether the job runs at `now` [s] (and if so, the next time is set)."""
        if now < self.next:
            return False
        self.next += self.period
        if self.next < now:
            self.next = now + self.period
        return True


TickT = TypeVar("TickT")
CommandT = TypeVar("CommandT")
TickT_co = TypeVar("TickT_co", covariant=True)
CommandT_contra = TypeVar("CommandT_contra", contravariant=True)


class SteppedRun(Protocol[CommandT_contra, TickT_co]):
    """What `RealTimeWorld` steps: a `services.vehicle_bridge.runner.ScenarioRun`."""

    dt: float  # [s] of simulated time a step
    steps: int  # steps so far, frozen or not
    started: bool  # unfrozen

    def start(self) -> None: ...
    def apply(self, command: CommandT_contra) -> None: ...
    def tick(self) -> TickT_co: ...


@dataclass(frozen=True)
class Wake(Generic[TickT]):
    """What one wake-up of the real-time loop does."""

    ticks: list[TickT]  # the steps run, in order: what each made due is published
    route: bool  # re-publish the route
    started_on_timeout: bool  # the start timeout unfroze the world at this wake-up
    lag_warning: int | None  # the times the world fell behind so far, when a (throttled) warning is due


class RealTimeWorld(Generic[CommandT, TickT]):
    """A `ScenarioRun` stepped in real time × `scale`: frozen at t = 0 until a command that follows a path
    (or `start_timeout` [s] after `begin`), paced by a `Pacer`, the route re-published every second."""

    def __init__(self, run: SteppedRun[CommandT, TickT], scale: float, start_timeout: float, begin: float):
        self.run, self.scale, self.start_timeout = run, scale, start_timeout
        self.begin_at(begin)

    def begin_at(self, begin: float) -> None:
        """Start the clocks (the start timeout, the pacing, the route's cadence) at wall time `begin` [s]."""
        self.begin = begin
        self.pacer = Pacer(self.run.dt, self.scale, begin)
        self.route = Cadence(ROUTE_PERIOD, begin)
        self._warned = -math.inf

    def command(self, command: CommandT, follows_path: bool) -> bool:
        """The newest command; the first one that follows a path unfreezes the world (True then)."""
        self.run.apply(command)
        if self.run.started or not follows_path:
            return False
        self.run.start()
        return True

    def wake(self, now: float) -> Wake[TickT]:
        """Run the steps due at wall time `now` [s]."""
        route = self.route.due(now)
        lags, due = self.pacer.lags, self.pacer.due(now, self.run.steps)
        warning = None
        if self.pacer.lags > lags and now - self._warned > LAG_WARNING_EVERY:
            warning, self._warned = self.pacer.lags, now
        timeout = due > 0 and not self.run.started and now - self.begin > self.start_timeout
        if timeout:
            self.run.start()
        return Wake([self.run.tick() for _ in range(due)], route, timeout, warning)

    def next_wake(self) -> float:
        """Wall time [s] at which the next step is due."""
        return self.pacer.wake(self.run.steps)


class Schedule:
    """Several periodic jobs, each on a `Cadence` of its own, all starting at `start` [s]."""

    def __init__(self, periods: list[float], start: float):
        self.cadences = [Cadence(p, start) for p in periods]

    def due(self, now: float) -> list[int]:
        """The indices of the jobs that run at `now` [s], in order."""
        return [i for i, c in enumerate(self.cadences) if c.due(now)]

    @property
    def next(self) -> float:
        """Wall time [s] at which the next job is due."""
        return min(c.next for c in self.cadences)
