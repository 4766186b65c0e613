"""The in-process closed loop (what `fcp sim` runs) on the example scenarios."""

from pathlib import Path

import numpy as np
import pytest

from bench.montecarlo import trial_scenario
from common.scenario import load_scenario
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner

SCENARIOS = sorted((Path(__file__).parents[2] / "scenarios").glob("*.json"))


# stalled_centre's nominal gap (2.1 m for a 1.8 m ego) is under the governor's gap_margin: it stops short
STOPS_SHORT = {"stalled_centre"}


@pytest.mark.parametrize("path", [p for p in SCENARIOS if p.stem not in STOPS_SHORT], ids=lambda p: p.stem)
def test_each_example_scenario_passes(path):
    sc = load_scenario(path)
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    r = outcome.report
    assert not r.collision, r.metrics
    assert not r.left_road
    assert r.reached_goal and r.completion_time <= sc.time_limit
    assert r.passed
    assert r.planner_stats.cycles > 10 and r.planner_stats.fallbacks == 0
    assert r.metrics.min_obstacle_distance > 0.0


@pytest.mark.parametrize("name", sorted(STOPS_SHORT))
def test_a_marginal_gap_ends_in_a_stop_short_of_the_car(name):
    # the car is at rest 15 s in; the scenario's 40 s would only add cycles of standing still
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index(name)]).model_copy(update={"time_limit": 20.0})
    outcome = run_closed_loop(sc, Planner.for_scenario(sc), keep_cycles=True)
    r = outcome.report
    assert not r.collision and not r.left_road and not r.reached_goal
    assert r.metrics.min_obstacle_distance > 0.5
    assert outcome.cycles[-1].scene.ego.speed < 0.05  # stopped, not still rolling towards the car
    assert outcome.cycles[-1].partition.blocked  # it stopped because the governor blocked the car, not by accident


def test_deterministic_per_seed():
    # the first 8 s (80 cycles, past the first obstacles) show it as well as the whole 40 s
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index("mushr_track")]).model_copy(
        update={"time_limit": 8.0})
    a = run_closed_loop(sc, Planner.for_scenario(sc), seed=5)
    b = run_closed_loop(sc, Planner.for_scenario(sc), seed=5)
    c = run_closed_loop(sc, Planner.for_scenario(sc), seed=6)
    assert np.array_equal(a.trajectory, b.trajectory)
    assert a.report.metrics == b.report.metrics and a.report.completion_time == b.report.completion_time
    assert a.report.metrics != c.report.metrics and not np.array_equal(a.trajectory, c.trajectory)


# Randomized trials of the issue-13 scenarios (noise 0.3 m / 0.05 rad), one policy each: the governor
# must neither hit the car nor flip sides; a trial whose gaps do not fit ends in a stop short of it.
NOISY = [("stalled_centre", "risk", 2), ("alternating_sides", "cost", 1), ("risk_both_gaps", "risk", 3),
         ("stalled_centre", "hysteresis", 5)]


@pytest.mark.parametrize(("name", "policy", "trial"), NOISY, ids=lambda v: str(v))
def test_noisy_trials_never_collide_nor_flip_sides(name, policy, trial):
    base = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index(name)])
    sc = trial_scenario(base, trial)
    r = run_closed_loop(sc, Planner.for_scenario(sc, policy=policy), seed=base.seed + trial).report
    assert not r.collision and not r.left_road
    assert all(n <= 1 for n in r.side_switches.values()), r.side_switches
    if not r.reached_goal:  # stopped short of a blocked road: clear of the car, not touching it
        assert r.metrics.min_obstacle_distance > 0.5


def test_an_optimizer_that_dies_beside_the_parked_cars_is_braked_for_on_the_path_and_the_drive_goes_on():
    """No path for 2.2 s from t = 3.5 s (the containers test's SIGKILLed optimizer, back 1.1–2.2 s later), as
    the ego swerves round parked_1 with the oncoming car ahead: the tracker's minimal-risk stop follows the last
    path out of the oncoming car's band (it keeps its speed to where comfort braking rests it past the band, and
    never speeds up; with the outage 8 s long it rests there, and the oncoming car passes it clear), and the
    restarted optimizer (no warm start) plans on from where the car is. The wheel held
    where it was ran the car 0.26 m towards parked_2 (0.10 m from it), where no path cleared the margin again: it
    stood there to the time limit; a stop in place stood it in the oncoming car's band."""
    from composition.closed_loop import ClosedLoopConfig, PathOutage, Restartable

    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index("paper_comparative")])
    planner = Planner.for_scenario(sc)
    assert isinstance(planner, Restartable)
    outcome = run_closed_loop(sc, planner, config=ClosedLoopConfig(path_outage=PathOutage(start=3.5, duration=2.2)))
    r = outcome.report
    t, speed = outcome.states[:, 0], outcome.states[:, 4]
    before = speed[np.searchsorted(t, 3.5)]
    out = (t > 3.5) & (t < 5.7)
    assert speed[out].max() <= before + 0.05  # it does not speed up on a stale path
    assert r.passed and not r.collision, (r.first_collision, r.completion_time)
    assert r.metrics.min_obstacle_distance > 0.3
    # the same outage for 8 s: the stop it drives to is made, out of the band the oncoming car then passes through
    from bench.rests import car_passing_at_rest

    long = run_closed_loop(sc, Planner.for_scenario(sc), config=ClosedLoopConfig(path_outage=PathOutage(start=3.5,
                                                                                                        duration=8.0)))
    t, x, y, _, speed = (long.states[:, i] for i in range(5))
    stood = (t > 3.5) & (t < 11.5) & (speed < 0.05)
    assert stood.any() and speed[(t > 10.5) & (t < 11.5)].max() < 0.05  # at rest before the paths come back
    assert car_passing_at_rest(sc, sc.seed, t[stood], x[stood], y[stood], speed[stood]) is None
    assert not long.report.collision
