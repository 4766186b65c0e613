"""When the recorder hands its file to the OS (pure, clock injected [s], monotonic).

A chunk in progress lives in memory; a killed recorder loses it. So the recorder flushes at least every
`flush_period` while something was written: after a write once the period has passed, and from a timer
every half period (a quiet bus still gets its last messages out). Progress lines go to a terminal at
most every `PROGRESS_PERIOD`.
"""

from __future__ import annotations

PROGRESS_PERIOD = 2.0  # [s] between two progress lines on a terminal


class FlushClock:
    """The flush cadence of one output file (see the module docstring)."""

    def __init__(self, period: float, now: float):
        if period <= 0.0:
            raise ValueError(f"flush period must be positive, got {period}")
        self.period = period
        self.dirty = False  # written since the last flush
        self.last = now  # time of the last flush
        self._progress = now

    def wrote(self, now: float) -> bool:
        """Something was written at `now`; True when a flush is due (a period since the last)."""
        self.dirty = True
        return now - self.last >= self.period

    def timer_due(self, now: float) -> bool:
        """The half-period timer fired at `now`; True when it should flush (half a period since the last)."""
        return now - self.last >= self.period / 2

    def flushed(self, now: float) -> bool:
        """A flush at `now`; returns whether there was anything to hand over (it is clean afterwards)."""
        dirty, self.dirty, self.last = self.dirty, False, now
        return dirty

    def progress_due(self, now: float) -> bool:
        """Whether a progress line is due at `now` (and if so, the next one counts from now)."""
        if now - self._progress < PROGRESS_PERIOD:
            return False
        self._progress = now
        return True
