"""`fcp bench commonroad` on the small CommonRoad scenario of tests/common/test_commonroad.py (FCP only:
the reactive planner takes seconds a cycle on this machine; bench/RESULTS.md has both)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")
pytest.importorskip("commonroad_dc")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "common" / "commonroad"))
from commonroad_helpers import write_bay_goal, write_scenario

from bench import commonroad as bench_cr
from cli.main import main


def test_the_bench_scores_fcp_with_commonroads_checker_under_both_predictions(tmp_path, capsys):
    write_scenario(tmp_path / "ZAM_Fcp-1_4_T-1.xml", goal_x=60.0, parked_x=150.0)
    assert main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--json",
                 "--out", str(tmp_path / "solutions")]) == 0
    result = bench_cr.BenchResult.model_validate(json.loads(capsys.readouterr().out))
    assert [r.prediction for r in result.rows] == ["cv", "recorded"]
    for row in result.rows:
        assert (row.planner, row.goal_reached, row.valid, row.collision, row.why) == ("fcp", True, True, False, "")
        assert row.cycles > 10 and 0 < row.plan_ms_p50 <= row.plan_ms_max and row.error is None
        assert (tmp_path / "solutions" / f"ZAM_Fcp-1_4_T-1.fcp.{row.prediction}.xml").is_file()
    assert [(s.label, s.goals, s.feasible_goals) for s in result.summary] == [("fcp cv", 1, 1), ("fcp recorded", 1, 1)]
    assert result.p50_ratio is None
    table = bench_cr.markdown(result)
    assert "| fcp cv | 1/1 | 1/1 | 1/1 | 0 | 0 |" in table and "| fcp recorded | 1/1 | 1/1 | 1/1 | 0 | 0 |" in table


def test_the_bench_goes_on_past_a_file_it_cannot_drive_and_says_why(tmp_path, capsys):
    # a file commonroad-io cannot read, one without a goal the route planner can route to, and a good one
    (tmp_path / "ZAM_Broken-1_1_T-1.xml").write_text("<commonRoad><unclosed>")
    write_scenario(tmp_path / "ZAM_Fcp-1_16_T-1.xml", goal_x=60.0, parked_x=150.0)
    assert main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--predictions", "cv",
                 "--json", "--quiet", "--out", str(tmp_path / "solutions")]) == 0
    result = bench_cr.BenchResult.model_validate(json.loads(capsys.readouterr().out))
    broken, good = result.rows
    assert broken.scenario == "ZAM_Broken-1_1_T-1.xml" and not broken.valid and broken.steps == 0
    assert broken.error.startswith(f"{tmp_path / 'ZAM_Broken-1_1_T-1.xml'}: not a CommonRoad scenario")
    assert good.valid and good.error is None
    (summary,) = result.summary
    assert (summary.drives, summary.failed, summary.valid) == (2, 1, 1)
    assert broken.error[:60] in bench_cr.markdown(result)


def test_an_invalid_fcp_solution_is_explained_in_one_line(tmp_path):
    from common import commonroad
    from composition.closed_loop import run_closed_loop
    from composition.pipeline import Planner

    write_scenario(tmp_path / "ZAM_Fcp-1_17_T-1.xml", goal_x=60.0, parked_x=150.0)
    sc = commonroad.convert(tmp_path / "ZAM_Fcp-1_17_T-1.xml").scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    verdict = {"valid": False, "goal_reached": False, "off_road": False, "feasible": True, "message": ""}
    stopped = outcome.states[: len(outcome.states) // 3]  # as if the drive had ended a third of the way
    t, v = stopped[-1, 0], stopped[-1, 4]
    why = bench_cr.explain(sc, outcome.report.model_copy(update={"reached_goal": False}), stopped, verdict)
    assert why.startswith(f"goal not reached: ended at t {t:.1f} s, s ") and f"{v:.1f} m/s (goal s {sc.goal.s:.1f}" in why
    why = bench_cr.explain(sc, outcome.report, outcome.states, verdict)  # in the region along the path only
    assert why.startswith("in the goal along the path but not CommonRoad's (position across, orientation)")
    why = bench_cr.explain(sc, outcome.report, outcome.states, {**verdict, "goal_reached": True, "off_road": True})
    assert why.startswith("off the lanelets (CommonRoad's road boundary): ended at")
    why = bench_cr.explain(sc, outcome.report, outcome.states, {**verdict, "goal_reached": True, "feasible": False})
    assert why == "a KS transition not feasible for the vehicle type"


def test_a_goal_reached_by_an_infeasible_trajectory_is_not_a_feasible_goal():
    row = {"scenario": "S.xml", "solution": "S.sol.xml", "max_abs_jerk": 0.0, "steps": 10, "cycles": 10, "plan_ms_p50": 1.0, "plan_ms_max": 1.0,
               "valid": False, "goal_reached": True, "collision": False, "off_road": False, "cost": 1.0, "cost_function": "JB1",
               "message": ""}
    rows = [bench_cr.Row(planner="reactive", feasible=False, **row), bench_cr.Row(planner="fcp", feasible=True, **row)]
    summary = {s.planner: s for s in bench_cr.summarize(rows, {("fcp", "recorded"): [1.0],
                                                              ("reactive", "recorded"): [9.0]}, 1)}
    assert (summary["reactive"].goals, summary["reactive"].feasible_goals) == (1, 0)
    assert (summary["fcp"].goals, summary["fcp"].feasible_goals) == (1, 1)


def test_an_unknown_planner_or_an_empty_folder_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as empty:
        main(["bench", "commonroad", "--scenarios", str(tmp_path)])
    assert empty.value.code == 2 and "no CommonRoad file" in capsys.readouterr().err
    write_scenario(tmp_path / "ZAM_Fcp-1_5_T-1.xml")
    with pytest.raises(SystemExit) as unknown:
        main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "astar"])
    assert unknown.value.code == 2 and "unknown ['astar']" in capsys.readouterr().err


def test_fcp_is_driven_once_per_policy_and_seed_under_the_noise_asked_for(tmp_path, capsys):
    write_scenario(tmp_path / "ZAM_Fcp-1_6_T-1.xml", goal_x=60.0, parked_x=150.0)
    assert main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--json", "--quiet",
                 "--position-noise", "0.1", "--heading-noise", "0.02", "--seeds", "2", "--policies", "cost,risk",
                 "--predictions", "cv", "--out", str(tmp_path / "solutions")]) == 0
    result = bench_cr.BenchResult.model_validate(json.loads(capsys.readouterr().out))
    assert sorted((r.policy, r.seed) for r in result.rows) == [("cost", 0), ("cost", 1), ("risk", 0), ("risk", 1)]
    assert (result.trials.position_noise, result.trials.heading_noise) == (0.1, 0.02)
    # the noise reaches the drives: the two seeds of one policy drive differently
    by = {(r.policy, r.seed): Path(r.solution).read_text() for r in result.rows}
    assert by[("cost", 0)] != by[("cost", 1)]
    assert result.summary[0].drives == 4 and result.summary[0].scenarios == 1
    assert len(list((tmp_path / "solutions").glob("*.xml"))) == 4
    with pytest.raises(SystemExit) as bad:
        main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--policies", "coin"])
    assert bad.value.code == 2 and "--policies: unknown ['coin']" in capsys.readouterr().err
    with pytest.raises(SystemExit) as negative:
        main(["bench", "commonroad", "--scenarios", str(tmp_path), "--planners", "fcp", "--seeds", "0"])
    assert negative.value.code == 2 and "--seeds" in capsys.readouterr().err


def test_a_goal_region_beside_the_road_is_the_why_of_a_missed_goal(tmp_path):
    # the conversion's line for a region off the road (ZAM_Loading_Bay's bays) is the reason given, not the s-range
    from common import commonroad
    from composition.closed_loop import run_closed_loop
    from composition.pipeline import Planner

    conversion = commonroad.convert(write_bay_goal(tmp_path, "ZAM_Fcp-1_18_T-1", (60.0, -26.5), np.pi / 2))
    sc = conversion.scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    verdict = {"valid": False, "goal_reached": False, "off_road": False, "feasible": True, "message": ""}
    report = outcome.report.model_copy(update={"reached_goal": False})
    beside = commonroad.off_road_goal(conversion.warnings)
    assert beside == ("the region lies -33.0 to -20.0 m beside the path, off the road there (-1.8 to 5.3 m; a bay off "
                      "the lanelet network)")
    why = bench_cr.explain(sc, report, outcome.states, verdict, 2, beside)
    assert why.startswith(f"problem 7: goal off the road: {beside}; ended at t ")
    assert commonroad.off_road_goal(["goal.orientation: elsewhere"]) is None
    assert bench_cr.explain(sc, report, outcome.states, verdict).startswith("goal not reached: ended at")
