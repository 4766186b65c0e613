"""WallRun: the drive behind a real-time bridge — frozen start with preview frames, commands, path latencies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.model import Corridor, FrenetScene, Grid, PathStatus, RoadLimits
from common.model import Path as LocalPath
from common.scenario import load_scenario
from services.vehicle_bridge.wall import WallRun
from simulation.drive import Drive
from simulation.world import ActuatorCommand

ROOT = Path(__file__).resolve().parents[3]
MUSHR = load_scenario(ROOT / "scenarios" / "mushr_track.json")
NOISY = MUSHR.model_copy(update={"perception": MUSHR.perception.model_copy(update={"position_noise_std": 0.05})})
GO = ActuatorCommand(accel=2.0, steer=0.0, speed_target=1.0)


def _path() -> LocalPath:
    s = np.linspace(0.0, 5.0, 26)
    z = np.zeros_like(s)
    return LocalPath(s=s, d=z, phi=z, u=z[:-1], x=s, y=z, yaw=z, kappa=z)


def test_frozen_ticks_send_previews_then_the_drive_starts_with_the_in_process_frames():
    run = WallRun(Drive(NOISY, seed=1))
    ticks = [run.tick() for _ in range(25)]
    assert run.drive.t == 0.0 and not run.drive.log.t  # frozen: nothing driven, nothing logged
    assert [t.frame.id for t in ticks if t.frame is not None] == [0, 1, 2, 3, 4]  # 10 Hz, 0.02 s ticks
    assert all(t.state.x == ticks[0].state.x and t.pace is None for t in ticks)
    run.apply(GO)
    run.tick()
    assert run.drive.t == 0.0  # a command alone does not unfreeze the world
    run.start()
    first = run.tick()
    assert first.frame is not None and first.frame.id == 6 and first.pace == pytest.approx(MUSHR.ego.cruise_speed)
    fresh = Drive(NOISY, seed=1).observe().frame
    assert [(o.x, o.y) for o in first.frame.objects] == [(o.x, o.y) for o in fresh.objects]
    assert run.drive.t == pytest.approx(0.02) and len(run.drive.log.t) == 1


def test_the_last_command_holds_until_the_watchdog_brakes():
    run = WallRun(Drive(MUSHR, seed=1))
    run.start()
    for _ in range(25):
        run.apply(GO)
        run.tick()
    v_peak = run.drive.world.ego_state().speed
    assert v_peak > 0.5
    for _ in range(12):  # 0.24 s: held, within the 0.25 s watchdog
        run.tick()
    assert run.drive.world.ego_state().speed > v_peak
    for _ in range(50):  # then max_decel 2.5 m/s² stops it within 0.5 s
        run.tick()
    assert run.drive.world.ego_state().speed == 0.0


def test_each_new_cycle_is_planned_once_with_its_latency_from_the_frame():
    run = WallRun(Drive(MUSHR))
    run.start()
    run.published(0, 1_000_000_000)
    run.published(1, 1_100_000_000)
    assert run.observe_path(0, PathStatus.OPTIMAL, _path(), None, 1_004_000_000) is None  # no corridor seen yet
    s = np.linspace(0.0, 5.0, 26)
    run.seen.corridor = Corridor(s=s, d_lb=-np.ones(26), d_ub=np.ones(26), blocked=np.zeros(26, bool))
    run.seen.scene = FrenetScene(ego=None, static=(), dynamic=(), grid=Grid(0.0, 0.2, 26), road=RoadLimits(-1, 1))
    assert run.observe_path(0, PathStatus.OPTIMAL, _path(), None, 1_004_000_000) == pytest.approx(4.0)
    assert run.observe_path(0, PathStatus.OPTIMAL, _path(), None, 1_050_000_000) is None  # the same cycle again
    assert run.observe_path(1, PathStatus.FALLBACK, _path(), None, 1_120_000_000) == pytest.approx(20.0)
    assert run.observe_path(9, PathStatus.OPTIMAL, _path(), None, 1_200_000_000) is None  # a frame never sent here
    stats = run.drive.planner_stats()
    assert stats.cycles == 2 and stats.fallbacks == 1 and stats.plan_ms_max == pytest.approx(20.0)
