"""The in-process closed loop (what `fcp sim` runs) on the example scenarios."""

from pathlib import Path

import pytest

from bench.montecarlo import trial_scenario
from common.scenario import load_scenario
from runtime.closed_loop import run_closed_loop
from runtime.pipeline import Planner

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
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index(name)])
    outcome = run_closed_loop(sc, Planner.for_scenario(sc), keep_cycles=True)
    r = outcome.report
    assert not r.collision and not r.left_road and not r.reached_goal
    assert r.metrics.min_obstacle_distance > 0.5
    assert outcome.cycles[-1].partition.blocked  # it stopped because the governor blocked the car, not by accident


def test_deterministic_per_seed():
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index("mushr_track")])
    a = run_closed_loop(sc, Planner.for_scenario(sc), seed=5).report
    b = run_closed_loop(sc, Planner.for_scenario(sc), seed=5).report
    c = run_closed_loop(sc, Planner.for_scenario(sc), seed=6).report
    assert a.metrics == b.metrics and a.completion_time == b.completion_time
    assert a.metrics != c.metrics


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
