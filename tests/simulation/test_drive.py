"""Drive: the one drive loop of `fcp sim` and the lockstep bridge — frames, pace, end rules, report, figure."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from common.model import Corridor, FrenetScene, Grid, Partition, PathStatus, RoadLimits
from common.model import Path as LocalPath
from common.plotting import plot_run
from common.scenario import Goal, Interval, Source, load_scenario
from simulation.drive import Drive, DriveConfig, Planned
from simulation.world import ActuatorCommand

ROOT = Path(__file__).resolve().parents[2]
MUSHR = load_scenario(ROOT / "scenarios" / "mushr_track.json")
NOISY = MUSHR.model_copy(update={"perception": MUSHR.perception.model_copy(update={"position_noise_std": 0.05})})


def _straight_path(s0: float = 0.0) -> LocalPath:
    s = np.linspace(s0, s0 + 5.0, 26)
    z = np.zeros_like(s)
    return LocalPath(s=s, d=z, phi=z, u=z[:-1], x=s, y=z, yaw=z, kappa=z)


def _planned(status: PathStatus = PathStatus.OPTIMAL, lower: tuple[str, ...] = (), upper: tuple[str, ...] = (),
             ms: float = 1.0) -> Planned:
    s = np.linspace(0.0, 5.0, 26)
    corridor = Corridor(s=s, d_lb=np.full_like(s, -0.3), d_ub=np.full_like(s, 0.7), blocked=np.zeros(len(s), bool))
    scene = FrenetScene(ego=None, static=(), dynamic=(), grid=Grid(0.0, 0.2, 26), road=RoadLimits(-1.0, 1.0))
    return Planned(status, Partition(lower=lower, upper=upper, risk=(), blocked=(), policy="cost"), corridor,
                   _straight_path(), scene, ms)


def _drive(drive: Drive, speed: float = 1.0, max_steps: int = 20_000) -> int:
    """Straight ahead at `speed` (a P controller) until the drive ends; returns the steps taken."""
    for i in range(max_steps):
        ego = drive.observe().ego
        drive.advance(ActuatorCommand(accel=2.0 * (speed - ego.speed), steer=0.0, speed_target=speed))
        if drive.finished:
            return i + 1
    raise AssertionError("the drive did not end")


def test_a_step_is_observed_once_and_takes_a_frame_at_the_perception_rate():
    drive = Drive(NOISY, seed=1)
    assert drive.dt == pytest.approx(0.02) and drive.steps_per_frame == 5  # 50 Hz control, 10 Hz perception
    first = drive.observe()
    assert drive.observe() is first  # no second perception, no second draw of noise
    frames = []
    for _ in range(12):
        step = drive.observe()
        frames.append(None if step.frame is None else step.frame.id)
        drive.advance(ActuatorCommand(0.5, 0.0, 1.0))
    assert frames == [0, None, None, None, None, 1, None, None, None, None, 2, None]
    assert drive.t == pytest.approx(12 * 0.02) and drive.steps == 12


def test_the_noise_comes_from_the_seed_and_previews_draw_from_a_stream_of_their_own():
    a, b = Drive(NOISY, seed=4), Drive(NOISY, seed=4)
    previews = [b.preview() for _ in range(3)]
    assert [p.id for p in previews] == [0, 1, 2]
    fa, fb = a.observe().frame, b.observe().frame
    assert fb.id == 3 and fa.id == 0
    assert [(o.x, o.y, o.yaw) for o in fa.objects] == [(o.x, o.y, o.yaw) for o in fb.objects]
    other = Drive(NOISY, seed=5).observe().frame
    assert [(o.x, o.y) for o in other.objects] != [(o.x, o.y) for o in fa.objects]
    assert [(o.x, o.y) for o in previews[0].objects] != [(o.x, o.y) for o in fa.objects]


def test_a_clear_road_passes_and_the_car_is_held_stopped_after_the_end():
    drive = Drive(MUSHR.model_copy(update={"obstacles": []}), seed=2)
    steps = _drive(drive)
    report = drive.report()
    assert report.passed and report.reached_goal and not report.collision and not report.left_road
    assert report.seed == 2 and report.clock == "sim" and report.error is None
    assert report.completion_time == pytest.approx(steps * drive.dt, abs=0.021)
    assert 10.0 < report.completion_time < 12.5  # 10 m at up to 1 m/s from rest
    n = len(drive.log.t)
    for _ in range(200):
        drive.advance(ActuatorCommand(accel=2.0, steer=0.3, speed_target=1.0))  # braked, whatever it is told
    assert len(drive.log.t) == n and drive.world.ego_state().speed == 0.0


def test_a_parked_car_in_the_lane_is_a_collision():
    drive = Drive(MUSHR, seed=3)
    _drive(drive)
    report = drive.report()
    assert report.collision and not report.passed and report.reached_goal


def test_the_time_limit_ends_the_drive_and_an_error_fails_it():
    drive = Drive(MUSHR.model_copy(update={"time_limit": 1.0}), seed=3)
    assert _drive(drive, speed=0.0) == 50
    report = drive.report(clock="wall", error="optimizer did not answer")
    assert not report.reached_goal and not report.passed and report.completion_time is None
    assert report.clock == "wall" and report.error == "optimizer did not answer"


def test_a_timed_goal_paces_the_car_and_its_region_end_ends_the_drive():
    goal = Goal(s=6.0, s_max=7.0, time=Interval(lo=20.0, hi=22.0))
    drive = Drive(MUSHR.model_copy(update={"obstacles": [], "goal": goal}), seed=2)
    # cruising (0.8 m/s) would leave the region (its last 0.25 m kept) before the window opens (+ 0.5 s): slower,
    # but no slower than half the cruise speed (no stand to wait for the window)
    assert drive.observe().pace == pytest.approx(0.4)
    _drive(drive, speed=2.0)  # too fast: past s_max long before the window opens
    report = drive.report()
    assert not report.reached_goal and drive.t < 20.0
    s_end = float(drive.ref.to_frenet(np.array([drive.log.x[-2], drive.log.y[-2]]))[0])
    assert 7.0 < s_end < 7.2


def test_a_commonroad_goal_ends_the_drive_on_the_scenarios_next_time_step():
    source = Source(format="commonroad", file="x.xml", benchmark_id="X", planning_problem_id=1, dt=0.3,
                    vehicle_type=2)
    drive = Drive(MUSHR.model_copy(update={"obstacles": [], "format": "fcp-scenario/2", "source": source}), seed=2)
    _drive(drive)
    report = drive.report()
    assert report.reached_goal
    assert drive.t >= report.completion_time
    assert math.isclose(drive.t / 0.3, round(drive.t / 0.3), abs_tol=1e-6)  # on a multiple of the step
    assert drive.t - report.completion_time < 0.3 + 1e-9


def test_planned_cycles_give_the_statistics_side_switches_and_a_figure_every_frame_period(tmp_path):
    drive = Drive(MUSHR.model_copy(update={"obstacles": []}), config=DriveConfig(frame_period=3.0))
    pattern = ["lower", "lower", "upper", "lower"]  # the side given to obstacle "a", frame after frame
    given = []
    for i in range(400):  # 8 s: the goal 10 m away is not reached at 1 m/s
        step = drive.observe()
        if step.frame is not None:
            side = pattern[step.frame.id % 4]
            given.append(side)
            drive.planned(_planned(PathStatus.FALLBACK if step.frame.id == 1 else PathStatus.OPTIMAL,
                                   lower=("a",) if side == "lower" else (), upper=("a",) if side == "upper" else (),
                                   ms=float(step.frame.id)))
        drive.advance(ActuatorCommand(accel=1.0 if i < 50 else 0.0, steer=0.0, speed_target=1.0))
    assert not drive.finished
    stats = drive.planner_stats()
    assert stats.cycles == 80 == sum(drive.log.cycle_sample) and stats.fallbacks == 1
    assert stats.plan_ms_p50 == pytest.approx(39.5) and stats.plan_ms_max == 79.0
    changes = sum(a != b for a, b in itertools.pairwise(given))
    assert drive.report().side_switches == {"a": changes} and changes == 40  # 2 of every 4 frames
    times = [f.t for f in drive.frames]
    assert times[0] == 0.0 and np.allclose(np.diff(times), 3.0) and len(times) == 3  # t = 0, 3, 6 s
    f = drive.frames[0]
    assert f.path_xy.shape == (26, 2) and np.allclose(f.lb_xy[:, 1], -0.3) and np.allclose(f.ub_xy[:, 1], 0.7)
    out = tmp_path / "run.png"
    plot_run(drive.frames, drive.trajectory, drive.scenario, drive.ref, "test", out)
    assert out.stat().st_size > 1000


def test_the_report_counts_the_steps_braked_beyond_max_decel():
    vehicle = MUSHR.ego.vehicle.model_copy(update={"physical_decel": MUSHR.ego.vehicle.max_decel + 2.0})
    drive = Drive(MUSHR.model_copy(update={"ego": MUSHR.ego.model_copy(update={"vehicle": vehicle})}), seed=3)
    decel = vehicle.max_decel
    for accel in (-0.5 * decel, -decel, -(decel + 1.0), -(decel + 2.0), -(decel + 5.0)):
        drive.observe()
        drive.advance(ActuatorCommand(accel=accel, steer=0.0, speed_target=0.0))
    drive.advance(None)  # the last command held: not one more command
    assert drive.report().emergency_braking_steps == 3
    assert Drive(MUSHR, seed=3).report().emergency_braking_steps == 0
