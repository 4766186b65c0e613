"""ScenarioRun: frozen start, publishing cadence, the end of a run, planner statistics and frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.model import Corridor, PathStatus
from common.model import Path as LocalPath
from common.plotting import plot_run
from common.scenario import load_scenario
from services.vehicle_bridge.runner import ScenarioRun
from services.vehicle_bridge.sim import ActuatorCommand

ROOT = Path(__file__).resolve().parents[3]
MUSHR = load_scenario(ROOT / "scenarios" / "mushr_track.json")


def _straight_path(s0: float = 0.0) -> LocalPath:
    s = np.linspace(s0, s0 + 5.0, 26)
    z = np.zeros_like(s)
    return LocalPath(s=s, d=z, phi=z, u=z[:-1], x=s, y=z, yaw=z, kappa=z)


def _corridor(s0: float = 0.0) -> Corridor:
    s = np.linspace(s0, s0 + 5.0, 26)
    return Corridor(s=s, d_lb=np.full_like(s, -0.3), d_ub=np.full_like(s, 0.7), blocked=np.zeros(len(s), bool))


def _drive(run: ScenarioRun, speed: float = 1.0, max_ticks: int = 20_000) -> int:
    """Straight ahead at `speed` (a P controller) until the run ends; returns the ticks taken."""
    for i in range(max_ticks):
        ego = run.world.ego_state()
        run.apply(ActuatorCommand(accel=2.0 * (speed - ego.speed), steer=0.0, speed_target=speed))
        if run.tick().finished:
            return i + 1
    raise AssertionError("the run did not end")


def test_frozen_until_started_while_frames_and_states_keep_coming():
    run = ScenarioRun(MUSHR, seed=1)
    ticks = [run.tick() for _ in range(50)]
    assert run.t == 0.0 and not run.log.t
    frames = [t.perception.frame for t in ticks if t.perception is not None]
    assert frames == [0, 1, 2, 3, 4]  # 10 Hz perception, 0.01 s ticks
    assert sum(t.state is not None for t in ticks) == 25  # 50 Hz state
    assert all(t.state.x == 0.0 for t in ticks if t.state is not None)
    run.apply(ActuatorCommand(accel=2.0, steer=0.0, speed_target=1.0))
    run.tick()
    assert run.t == 0.0  # a command alone does not unfreeze the world
    run.start()
    for _ in range(30):  # the command holds for the 0.25 s watchdog timeout, then the car brakes
        run.tick()
    assert run.world.ego_state().speed > 0.0
    for _ in range(20):
        run.tick()
    assert run.t == pytest.approx(0.5)
    assert len(run.log.t) == 50 and sum(run.log.cycle_sample) == 5  # one sample per perception frame


def test_watchdog_brakes_without_fresh_commands():
    run = ScenarioRun(MUSHR, seed=1)
    run.start()
    for _ in range(50):
        run.apply(ActuatorCommand(accel=2.0, steer=0.0, speed_target=1.0))
        run.tick()
    v_peak = run.world.ego_state().speed
    assert v_peak > 0.5
    for _ in range(100):  # 0.25 s watchdog, then max_decel 2.5 m/s² stops it in < 0.5 s
        run.tick()
    assert run.world.ego_state().speed == 0.0


def test_a_clear_road_passes_and_the_car_stays_stopped_after_the_end():
    run = ScenarioRun(MUSHR.model_copy(update={"obstacles": []}), seed=2)
    run.start()
    ticks = _drive(run)
    report = run.finish()
    assert report.passed and report.reached_goal and not report.collision and not report.left_road
    assert report.services is None and report.seed == 2 and report.scenario == "mushr_track"
    assert report.completion_time == pytest.approx(ticks * run.dt, abs=0.02)
    assert 10.0 < report.completion_time < 12.5  # 10 m at up to 1 m/s from rest
    n = len(run.log.t)
    for _ in range(200):
        run.apply(ActuatorCommand(accel=2.0, steer=0.3, speed_target=1.0))  # ignored after the end
        assert not run.tick().finished
    assert len(run.log.t) == n and run.world.ego_state().speed == 0.0


def test_a_parked_car_in_the_lane_is_a_collision():
    run = ScenarioRun(MUSHR, seed=3)
    run.start()
    _drive(run)
    report = run.finish()
    assert report.collision and not report.passed and report.reached_goal


def test_time_limit_ends_the_run():
    run = ScenarioRun(MUSHR.model_copy(update={"time_limit": 1.0}), seed=3)
    run.start()
    assert _drive(run, speed=0.0) == 100
    report = run.finish()
    assert not report.reached_goal and not report.passed and report.completion_time is None


def test_planner_stats_count_distinct_cycles_latency_and_fallbacks():
    run = ScenarioRun(MUSHR)
    path = _straight_path()
    run.published(0, 1_000_000_000)
    run.published(1, 1_100_000_000)
    assert run.observe_path(0, PathStatus.OPTIMAL, path, 1_004_000_000) == pytest.approx(4.0)
    assert run.observe_path(0, PathStatus.OPTIMAL, path, 1_050_000_000) is None  # same cycle again
    assert run.observe_path(1, PathStatus.FALLBACK, path, 1_120_000_000) == pytest.approx(20.0)
    assert run.observe_path(9, PathStatus.OPTIMAL, path, 1_200_000_000) is None  # a frame this run never sent
    stats = run.planner_stats()
    assert stats.cycles == 3 and stats.fallbacks == 1
    assert stats.plan_ms_p50 == pytest.approx(12.0) and stats.plan_ms_max == pytest.approx(20.0)


def test_frames_every_frame_period_once_a_path_is_known(tmp_path):
    run = ScenarioRun(MUSHR.model_copy(update={"obstacles": []}), frame_period=3.0)
    run.start()
    for _ in range(100):  # 1 s without any planner output: no frame to draw
        run.apply(ActuatorCommand(accel=1.0, steer=0.0, speed_target=1.0))
        run.tick()
    assert run.frames == []
    run.observe_path(0, PathStatus.OPTIMAL, _straight_path(), 0)
    run.observe_corridor(_corridor())
    _drive(run)
    times = [f.t for f in run.frames]
    assert times[0] == pytest.approx(1.0) and np.allclose(np.diff(times), 3.0)
    assert len(times) == 4  # t = 1, 4, 7, 10 s; the run ends a little after 10 s
    f = run.frames[0]
    assert f.path_xy.shape == (26, 2) and np.allclose(f.lb_xy[:, 1], -0.3) and np.allclose(f.ub_xy[:, 1], 0.7)
    out = tmp_path / "run.png"
    plot_run(run.frames, run.trajectory, run.scenario, run.ref, "test", out)
    assert out.stat().st_size > 1000
