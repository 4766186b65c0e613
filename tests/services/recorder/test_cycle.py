"""services/recorder/cycle.py: when the recorder flushes and prints progress (made-up clocks)."""

from __future__ import annotations

import pytest

from services.recorder.cycle import PROGRESS_PERIOD, FlushClock


def test_a_write_flushes_once_a_period_has_passed_since_the_last_flush():
    c = FlushClock(0.5, now=10.0)
    assert not c.wrote(10.2) and c.dirty
    assert c.wrote(10.5)
    assert c.flushed(10.5) and not c.dirty  # there was something to hand over
    assert not c.flushed(10.6)  # nothing written since: a no-op flush
    assert not c.wrote(10.7)  # counted from the last flush, not the last write


def test_the_timer_flushes_after_half_a_period():
    c = FlushClock(0.5, now=0.0)
    assert not c.timer_due(0.2) and c.timer_due(0.25)
    c.flushed(0.25)
    assert not c.timer_due(0.4) and c.timer_due(0.5)


def test_progress_lines_are_throttled():
    c = FlushClock(0.5, now=0.0)
    assert not c.progress_due(PROGRESS_PERIOD / 2)
    assert c.progress_due(PROGRESS_PERIOD) and not c.progress_due(PROGRESS_PERIOD + 0.1)
    assert c.progress_due(2 * PROGRESS_PERIOD + 0.1)


def test_a_period_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        FlushClock(0.0, now=0.0)
