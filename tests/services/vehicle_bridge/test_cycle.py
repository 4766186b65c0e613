"""services/vehicle_bridge/cycle.py: real-time pacing of the world, cadences (made-up clocks, no sleeping)."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.scenario import load_scenario
from services.vehicle_bridge.cycle import MAX_LAG, Cadence, Pacer, RealTimeWorld, Schedule
from services.vehicle_bridge.wall import WallRun
from simulation.drive import Drive
from simulation.world import ActuatorCommand

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "mushr_track.json"


def test_pacer_runs_the_steps_due_and_waits_for_the_next():
    pacer = Pacer(dt=0.01, scale=1.0, begin=100.0)
    assert pacer.due(100.0, 0) == 1  # step 0 is due at once
    assert pacer.wake(1) == pytest.approx(100.01)
    assert pacer.due(100.005, 1) == 0
    assert pacer.due(100.035, 1) == 3  # steps 1, 2, 3
    assert pacer.lags == 0


def test_pacer_time_scale_runs_the_world_faster():
    pacer = Pacer(dt=0.01, scale=5.0, begin=0.0)
    assert pacer.due(0.01, 0) == 6  # 0.05 s of world time in 0.01 s of wall time, and the step due now
    assert pacer.wake(6) == pytest.approx(0.012)


def test_pacer_falling_behind_runs_one_step_and_rebases_instead_of_bursting():
    pacer = Pacer(dt=0.01, scale=1.0, begin=0.0)
    assert pacer.due(0.0, 0) == 1
    late = 0.0 + 2 * MAX_LAG  # suspended for 0.5 s
    assert pacer.due(late, 1) == 1 and pacer.lags == 1
    assert pacer.wake(2) == pytest.approx(late + 0.01)
    assert pacer.due(late + 0.01, 2) == 1 and pacer.lags == 1


def test_pacer_refuses_a_non_positive_step():
    with pytest.raises(ValueError, match="positive"):
        Pacer(dt=0.0, scale=1.0, begin=0.0)


def test_cadence_keeps_its_period_and_restarts_after_a_stall():
    c = Cadence(1.0, start=10.0)
    assert [c.due(t) for t in (9.9, 10.0, 10.5, 11.0)] == [False, True, False, True]
    assert c.next == pytest.approx(12.0)
    assert c.due(15.3) and c.next == pytest.approx(16.3)  # one run for the stall, then from the present
    assert not c.due(15.9)
    with pytest.raises(ValueError):
        Cadence(0.0, 0.0)


def test_schedule_says_which_jobs_are_due_in_order():
    s = Schedule([0.02, 0.1, 1.0], start=0.0)
    assert s.due(0.0) == [0, 1, 2]
    assert s.next == pytest.approx(0.02)
    assert s.due(0.02) == [0] and s.due(0.1) == [0, 1]


def world(start_timeout: float = 30.0) -> RealTimeWorld:
    return RealTimeWorld(WallRun(Drive(load_scenario(SCENARIO), seed=1)), 1.0, start_timeout, begin=0.0)


def test_world_is_frozen_until_a_command_that_follows_a_path():
    w = world()
    first = w.wake(0.0)
    assert first.route and len(first.ticks) == 1 and not first.started_on_timeout
    assert w.run.drive.t == 0.0  # frozen: steps run, the world does not move
    assert not w.command(ActuatorCommand(accel=1.0, steer=0.0, speed_target=1.0), follows_path=False)
    assert w.command(ActuatorCommand(accel=1.0, steer=0.0, speed_target=1.0), follows_path=True)
    assert not w.command(ActuatorCommand(accel=1.0, steer=0.0, speed_target=1.0), follows_path=True)  # once
    wake = w.wake(0.1)
    assert len(wake.ticks) == 5 and not wake.route and w.run.drive.t == pytest.approx(5 * w.run.dt)


def test_world_starts_on_the_start_timeout_and_warns_of_lag_at_most_every_ten_seconds():
    w = world(start_timeout=0.5)
    for k in range(25):  # in step with the wall clock, no command
        assert not w.wake(k * 0.02).started_on_timeout
    assert not w.run.started
    late = w.wake(0.51)
    assert late.started_on_timeout and w.run.started and late.lag_warning is None
    assert w.wake(3.0).lag_warning == 1  # 2.5 s behind: one step, re-based, warned
    assert w.wake(5.0).lag_warning is None and w.pacer.lags == 2  # warned 2 s ago: not again yet
    assert w.wake(13.5).lag_warning == 3
    w.begin_at(100.0)
    assert w.pacer.lags == 0 and w.wake(100.0).route
