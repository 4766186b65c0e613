"""The in-process closed loop (what `fcp sim` runs) on the example scenarios."""

from pathlib import Path

import pytest

from common.scenario import load_scenario
from services.closed_loop import run_closed_loop
from services.pipeline import Planner

SCENARIOS = sorted((Path(__file__).parents[2] / "scenarios").glob("*.json"))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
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


def test_deterministic_per_seed():
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index("mushr_track")])
    a = run_closed_loop(sc, Planner.for_scenario(sc), seed=5).report
    b = run_closed_loop(sc, Planner.for_scenario(sc), seed=5).report
    c = run_closed_loop(sc, Planner.for_scenario(sc), seed=6).report
    assert a.metrics == b.metrics and a.completion_time == b.completion_time
    assert a.metrics != c.metrics
