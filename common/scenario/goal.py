"""The goal: passing s, or (version 2) a region along s with a time window and a speed interval, and the pace a
timed goal sets."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from common.model import Array
from common.scenario.ranges import ScenarioModel

# A timed goal's pace (`Goal.pace`)
REGION_MARGIN = 2.0  # [m] inside the region's ends the pace aims the car (at most a quarter of the region)
WINDOW_MARGIN = 0.5  # [s] after the window opens the pace aims the car into the region (at most a quarter of it)
PACE_FLOOR = 0.5  # [-] of the cruise speed: an early car waits for its window no slower than this
PACE_DECEL = 1.0  # [m/s²] the pace comes down to a speed interval's top by the region at this, in comfort
PACE_MIN = 1e-3  # [m/s] the least pace: a stand, to the tracker a positive speed


class Interval(ScenarioModel):
    lo: float = Field(ge=0, le=3600.0, description="lower end, 0 to 3600 (s for a time, m/s for a speed)")
    hi: float = Field(ge=0, le=3600.0, description="upper end, at least lo, at most 3600")

    @model_validator(mode="after")
    def _ordered(self) -> Interval:
        if self.hi < self.lo:
            raise ValueError(f"hi {self.hi:g} is below lo {self.lo:g}")
        return self

    def __contains__(self, v: float) -> bool:
        return self.lo - 1e-9 <= v <= self.hi + 1e-9


class Goal(ScenarioModel):
    s: float = Field(description="the run succeeds when the ego's s passes this [m]; ahead of the start, "
                                 "at most the route's length")
    s_max: float | None = Field(None, description="end of the goal region along s [m], above s (version 2; "
                                                  "default: no end)")
    time: Interval | None = Field(None, description="the ego must be in the region within this window [s] of "
                                                    "simulated time (version 2)")
    speed: Interval | None = Field(None, description="and at a speed within this interval [m/s] (version 2)")

    @model_validator(mode="after")
    def _region(self) -> Goal:
        if self.s_max is not None and self.s_max <= self.s:
            raise ValueError(f"s_max {self.s_max:g} m must be above s {self.s:g} m")
        return self

    @property
    def timed(self) -> bool:
        """True when the goal has a region end, a time window or a speed interval (more than passing s)."""
        return self.s_max is not None or self.time is not None or self.speed is not None

    def reached(self, s: Array, t: Array, speed: Array) -> NDArray[np.bool_]:
        """Per sample: the ego's s [m] in the region, t [s] in the window and speed [m/s] in the interval."""
        s, t, speed = (np.asarray(v, dtype=float) for v in (s, t, speed))
        ok = s >= self.s
        if self.s_max is not None:
            ok &= s <= self.s_max
        if self.time is not None:
            ok &= (t >= self.time.lo - 1e-9) & (t <= self.time.hi + 1e-9)
        if self.speed is not None:
            ok &= (speed >= self.speed.lo - 1e-9) & (speed <= self.speed.hi + 1e-9)
        return ok

    def pace(self, s: float, t: float, cruise: float, road_end: float = math.inf) -> float:
        """The speed to drive at [m/s] from s [m] at time t [s]: cruise, unless cruising would take the car past the
        region (`REGION_MARGIN` short of its end; an open region ends at `road_end` [m], the route's end) before
        shortly after the window opens (`WINDOW_MARGIN`): then the fastest speed that does not. Recomputed every
        step, so it needs no margin for the car's own lag.

        - No stop the goal does not ask for: an early car slows to at least `PACE_FLOOR` of cruise (it may then
          pass the region before the window opens, a missed goal rather than a car standing in a travel lane
          with recorded traffic behind it), unless the speed interval itself asks for less;
        - once the window is open and the car short of the region, fast enough to be in it before the window
          closes (by 5 %), above cruise if need be;
        - the speed interval: at least its lower end, and its upper end by the region, come down to at
          `PACE_DECEL` (a goal at rest is a stop inside the region).
        """
        v = cruise
        if self.time is not None:
            end = min(self.s_max if self.s_max is not None else math.inf, road_end)
            margin = min(REGION_MARGIN, 0.25 * (end - self.s)) if math.isfinite(end) else REGION_MARGIN
            due = self.time.lo + min(WINDOW_MARGIN, 0.25 * (self.time.hi - self.time.lo))
            if t < due:  # an early car: still short of the region's far end when the window opens
                v = min(cruise, max((end - margin - s) / (due - t), PACE_FLOOR * cruise))
            if s < self.s and t < self.time.hi:
                v = max(v, 1.05 * (self.s - s) / (self.time.hi - t))
        if self.speed is not None:
            v = max(v, self.speed.lo)
            entry = self.s + (min(REGION_MARGIN, 0.5 * (self.s_max - self.s)) if self.s_max is not None else 0.0)
            v = min(v, math.sqrt(self.speed.hi ** 2 + 2.0 * PACE_DECEL * max(entry - s, 0.0)))
        # a goal at rest is PACE_MIN: the tracker's speed planning divides by the speed it is asked for
        return max(v, PACE_MIN)
