"""Table I / Table II aggregation and their JSON fields (DESIGN §7), on made-up run reports."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from bench import compare, montecarlo
from bench.runs import Job, RunResult, markdown_table
from common.metrics import Metrics, PlannerStats, RunReport
from common.scenario import load_scenario

SCENARIO = load_scenario(Path(__file__).parents[2] / "scenarios" / "paper_comparative.json")


def _result(planner: str, tag: int, passed: bool = True, collision: bool = False, completion: float | None = 30.0,
            runtime: float = 0.01, **metrics: float) -> RunResult:
    base = {"max_delta_yaw": 0.1, "avg_delta_yaw": 0.01, "avg_path_deviation": 1.0, "min_obstacle_distance": 0.5,
            "avg_obstacle_distance": 5.0, "acc_min": -2.0, "acc_max": 1.0, "jerk_min": -3.0, "jerk_max": 3.0,
            "ang_acc_max": 1.0, "ang_jerk_max": 10.0}
    base.update(metrics)
    report = RunReport(scenario="s", planner=planner, passed=passed, collision=collision, left_road=False,
                       reached_goal=completion is not None, completion_time=completion, metrics=Metrics(**base),
                       planner_stats=PlannerStats(cycles=10, plan_ms_p50=1.0, plan_ms_max=2.0, fallbacks=tag))
    job = Job(scenario=SCENARIO, planner=planner, world_seed=1, planner_seed=tag, tag=tag)
    return RunResult(job=job, report=report, runtime_mean_s=runtime, runtime_max_s=2 * runtime)


def test_compare_averages_sampling_runs_and_passes_only_if_all_pass():
    runs = [_result("rrtstar", 0, max_delta_yaw=0.2, runtime=0.1),
            _result("rrtstar", 1, passed=False, max_delta_yaw=0.4, runtime=0.3)]
    row = compare.summarize(runs)
    assert row["passed"] is False and row["pass_rate"] == pytest.approx(0.5)
    assert row["max_delta_yaw"] == pytest.approx(0.3)
    assert row["runtime_s"] == pytest.approx(0.2) and row["runtime_max_s"] == pytest.approx(0.6)
    assert row["runs"] == 2 and row["fallbacks"] == pytest.approx(0.5)
    for key in ("passed", "runtime_s", "max_delta_yaw", "avg_delta_yaw", "avg_path_deviation",
                "min_obstacle_distance", "avg_obstacle_distance"):
        assert key in row
    json.dumps(row)


def test_compare_runs_deterministic_planners_once_and_sampling_ones_per_seed():
    jobs = compare.jobs_for(SCENARIO, ["fcp", "astar", "rrtstar", "birrtstar"], runs=3)
    by = {}
    for j in jobs:
        by.setdefault(j.planner, []).append(j.planner_seed)
    assert by == {"fcp": [0], "astar": [0], "rrtstar": [0, 1, 2], "birrtstar": [0, 1, 2]}
    assert all(j.world_seed == SCENARIO.seed for j in jobs)


def test_compare_rejects_unknown_planners():
    with pytest.raises(compare.UsageError):
        compare.parse_planners("fcp,dijkstra")
    assert compare.parse_planners(" fcp , astar ") == ["fcp", "astar"]


def test_montecarlo_mean_and_sample_std_skip_unfinished_trials():
    results = [_result("fcp", 0, completion=20.0, ang_jerk_max=4.0),
               _result("fcp", 1, completion=24.0, ang_jerk_max=8.0),
               _result("fcp", 2, passed=False, collision=True, completion=None, ang_jerk_max=6.0)]
    row = montecarlo.summarize(results)
    assert row["collisions"] == 1 and row["passed"] == 2 and row["completed"] == 2
    assert row["mean"]["completion_time"] == pytest.approx(22.0)
    assert row["std"]["completion_time"] == pytest.approx(np.std([20.0, 24.0], ddof=1))
    assert row["mean"]["ang_jerk_max"] == pytest.approx(6.0)
    assert row["std"]["ang_jerk_max"] == pytest.approx(2.0)
    assert row["failed_trials"] == [2]
    assert set(row["mean"]) == set(montecarlo.METRICS)


def test_montecarlo_cycle_figures_pool_every_call_of_every_trial_wall_and_cpu_apart():
    a, b = _result("fcp", 0), _result("fcp", 1)
    a = dataclasses.replace(a, cycle_ms=np.array([1.0, 2.0, 3.0]), cycle_cpu_ms=np.array([1.0, 1.0, 1.0]))
    b = dataclasses.replace(b, cycle_ms=np.array([4.0, 10.0]), cycle_cpu_ms=np.array([2.0, 4.0]))
    row = montecarlo.summarize([a, b])
    assert row["cycle"]["p50_ms"] == pytest.approx(3.0) and row["cycle"]["max_ms"] == pytest.approx(10.0)
    assert row["cycle"]["max_over_p50"] == pytest.approx(10.0 / 3.0)
    assert row["cycle"]["p99_ms"] == pytest.approx(np.percentile([1, 2, 3, 4, 10], 99))
    assert row["cycle_cpu"]["p50_ms"] == pytest.approx(1.0) and row["cycle_cpu"]["max_over_p50"] == pytest.approx(4.0)


def test_montecarlo_trials_are_randomized_reproducibly_and_shared_by_planners():
    jobs = montecarlo.jobs_for(SCENARIO, ["fcp", "astar"], trials=2)
    assert [(j.planner, j.tag) for j in jobs] == [("fcp", 0), ("astar", 0), ("fcp", 1), ("astar", 1)]
    assert jobs[0].scenario == jobs[1].scenario and jobs[0].scenario != jobs[2].scenario
    assert montecarlo.trial_scenario(SCENARIO, 1) == jobs[2].scenario
    moved = {o.id: o.frenet for o in jobs[0].scenario.obstacles}
    base = {o.id: o.frenet for o in SCENARIO.obstacles}
    r = SCENARIO.randomize
    for oid in r.ids:
        assert abs(moved[oid].s - base[oid].s) <= r.s / 2 and abs(moved[oid].d - base[oid].d) <= r.d / 2


def test_markdown_table_formats_booleans_and_floats():
    text = markdown_table(["a", "b"], [[True, 0.12345], [False, 1234.5]])
    assert text.splitlines()[2] == "| True | 0.123 |".replace("True", "Y")
    assert "| N | 1234.5 |" in text


def test_montecarlo_runs_fcp_once_per_policy_on_the_same_trials():
    jobs = montecarlo.jobs_for(SCENARIO, ["fcp", "astar"], trials=2, policies=["cost", "risk"])
    assert [(j.label, j.tag) for j in jobs] == [("fcp/cost", 0), ("fcp/risk", 0), ("astar", 0),
                                                ("fcp/cost", 1), ("fcp/risk", 1), ("astar", 1)]
    assert jobs[0].scenario == jobs[1].scenario == jobs[2].scenario
    assert montecarlo.parse_policies(" risk, cost,risk ") == ["risk", "cost"]
    with pytest.raises(compare.UsageError, match="known"):
        montecarlo.parse_policies("cost,greedy")


def test_montecarlo_counts_safe_stops_and_steady_sides():
    results = [_result("fcp", 0), _result("fcp", 1, passed=False, completion=None),
               _result("fcp", 2, passed=False, collision=True, completion=None)]
    results = [dataclasses.replace(r, report=r.report.model_copy(update={"side_switches": sw}))
               for r, sw in zip(results, [{"a": 1, "b": 0}, {"a": 0}, {"a": 2}])]
    row = montecarlo.summarize(results)
    assert row["stopped_short"] == 1 and row["goal_or_stop"] == 2
    assert row["steady_share"] == pytest.approx(2 / 3) and row["max_side_switches"] == 2
    assert "Side switches ≤ 1" in montecarlo.to_markdown(
        {"scenario": "s", "trials": 3, "planners": {"fcp/cost": row},
         "machine": {"date": "d", "cpu": "c", "cores": 2, "load_avg": [0, 0, 0]}})
