"""Driven trajectories as CommonRoad solutions and CommonRoad's checker on them (`common/commonroad/solutions.py`):
the round trip through commonroad-io's reader and checker, every planning problem in one solution, `fcp sim
--solution`. Runs in the CommonRoad venv (`.ci/run`)."""

from __future__ import annotations

import json

import pytest
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.solution import CommonRoadSolutionReader, VehicleModel, VehicleType
from commonroad_helpers import DT, write_scenario, write_two_problems

from cli.main import main
from common import commonroad
from common.scenario import ScenarioError
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner


def test_the_solution_round_trips_through_commonroads_reader_and_checker(tmp_path):
    xml = tmp_path / "ZAM_Fcp-1_2_T-1.xml"
    write_scenario(xml, goal_x=60.0, parked_x=150.0)  # a short drive: the goal before the parked car
    sc = commonroad.convert(xml).scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert outcome.report.reached_goal and not outcome.report.collision
    sol = tmp_path / "solution.xml"
    commonroad.write_solution(sc, outcome.states, sol)
    solution = CommonRoadSolutionReader.open(str(sol))
    (pps,) = solution.planning_problem_solutions
    assert (pps.planning_problem_id, pps.vehicle_model, pps.vehicle_type) == (7, VehicleModel.KS,
                                                                               VehicleType.BMW_320i)
    steps = [s.time_step for s in pps.trajectory.state_list]
    assert steps == list(range(len(steps))) and steps[-1] == pytest.approx(outcome.states[-1, 0] / DT, abs=1)
    assert pps.trajectory.state_list[0].position == pytest.approx([20.0, 0.0], abs=1e-6)
    verdict = commonroad.check_solution(xml, sol)
    assert verdict["valid"], verdict["message"]
    assert verdict["goal_reached"] and verdict["feasible"] and not verdict["collision"]


def test_the_drive_ends_on_a_time_step_of_the_scenario_with_a_state_in_the_goal(tmp_path):
    # the solution holds the states at the scenario's steps (0.1 s): a drive that ended the moment the goal was
    # reached, between two steps, could leave no state inside the region (tools/traffic_scenarios'
    # cutin_G24_15_2.5: goal reached at 18.42 s, the last state at 18.4 s 0.3 m short of it, not valid)
    xml = tmp_path / "ZAM_Fcp-1_7_T-1.xml"
    write_scenario(xml, goal_x=60.0, parked_x=150.0)
    sc = commonroad.convert(xml).scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    t_end = float(outcome.states[-1, 0])
    assert t_end / DT == pytest.approx(round(t_end / DT), abs=1e-6), t_end
    last = commonroad.ks_states(sc, outcome.states)[-1]
    _cr, problems = commonroad.read(xml)
    (problem,) = problems.planning_problem_dict.values()
    assert problem.goal.is_reached(last), (last.position, last.time_step)


def test_fcp_sim_writes_the_solution_and_commonroads_verdict(tmp_path, capsys):
    xml = tmp_path / "ZAM_Fcp-1_3_T-1.xml"
    write_scenario(xml, goal_x=60.0, parked_x=150.0)
    report, sol = tmp_path / "r.json", tmp_path / "s.xml"
    assert main(["sim", "--scenario", str(xml), "--report", str(report), "--solution", str(sol), "--quiet"]) == 0
    verdict = json.loads(report.read_text())["commonroad"]
    assert verdict["valid"] and verdict["solution"] == str(sol) and sol.is_file()
    assert "valid_solution=True" in capsys.readouterr().out


def test_a_map_whose_neighbours_loop_is_named_and_its_solution_checked_without_the_road_boundary(tmp_path):

    plain = tmp_path / "ZAM_Fcp-1_3_T-1.xml"
    write_scenario(plain, goal_x=60.0, parked_x=150.0)  # a solution of it is valid (the test above)
    cr, problems = commonroad.read(plain)
    assert commonroad.endless_lane_section(cr.lanelet_network) is None
    cr.lanelet_network.find_lanelet_by_id(2).adj_left = 1  # lane 2's left is lane 1 again: a loop, as on DEU_Neuweiler
    cr.lanelet_network.find_lanelet_by_id(2).adj_left_same_direction = True
    assert commonroad.endless_lane_section(cr.lanelet_network) == 1
    looped = tmp_path / "ZAM_Loop-1_1_T-1.xml"
    CommonRoadFileWriter(cr, problems, author="test", affiliation="", source="test",
                         tags=set()).write_to_file(str(looped), OverwriteExistingFile.ALWAYS)
    sc = commonroad.convert(looped).scenario
    sol = tmp_path / "solution.xml"
    commonroad.write_solution(sc, run_closed_loop(sc, Planner.for_scenario(sc)).states, sol)
    verdict = commonroad.check_solution(looped, sol)  # the checker's own boundary construction would never return
    assert verdict["goal_reached"] and not verdict["collision"] and verdict["feasible"]
    assert verdict["off_road"] is None and not verdict["valid"]
    assert verdict["message"].startswith("boundary_collision: not checked: lanelet 1's neighbours form a loop")


def test_every_planning_problem_converts_and_one_solution_holds_their_drives(tmp_path):
    from composition.closed_loop import run_closed_loop
    from composition.pipeline import Planner

    xml = write_two_problems(tmp_path / "ZAM_Fcp-1_8_T-1.xml", tmp_path / "ZAM_Fcp-1_9_T-1.xml")
    conversions = commonroad.convert_all(xml)
    assert [c.scenario.source.planning_problem_id for c in conversions] == [7, 9]
    # the first only, unless named; the warning names the others
    assert commonroad.convert(xml).warnings[0].startswith("planning_problem: 2 in the file ([7, 9]), only 7")
    assert commonroad.convert(xml, 9).scenario == conversions[1].scenario
    with pytest.raises(ScenarioError, match=r"planning_problem: no id 5 \(the file has \[7, 9\]\)"):
        commonroad.convert(xml, 5)
    drives = [(c.scenario, run_closed_loop(c.scenario, Planner.for_scenario(c.scenario)).states) for c in conversions]
    both, one = tmp_path / "both.xml", tmp_path / "one.xml"
    commonroad.write_solutions(drives, both)
    commonroad.write_solution(*drives[0], one)
    assert commonroad.check_solution(xml, both)["valid"]
    # CommonRoad's checker wants every planning problem solved
    lone = commonroad.check_solution(xml, one)
    assert not lone["valid"] and "MissingSolutionException" in lone["message"]


def test_fcp_sim_drives_every_planning_problem_into_one_solution(tmp_path):
    xml = write_two_problems(tmp_path / "ZAM_Fcp-1_10_T-1.xml", tmp_path / "ZAM_Fcp-1_11_T-1.xml")
    report, sol = tmp_path / "r.json", tmp_path / "s.xml"
    assert main(["sim", "--scenario", str(xml), "--report", str(report), "--solution", str(sol), "--quiet"]) == 0
    r = json.loads(report.read_text())
    assert sorted(r["planning_problems"]) == ["7", "9"] and r["passed"] and r["commonroad"]["valid"]
    assert main(["sim", "--scenario", str(xml), "--report", str(report), "--solution", str(sol), "--quiet",
                 "--planning-problem", "9"]) == 0
    one = json.loads(report.read_text())
    assert one["passed"] and not one["commonroad"]["valid"]  # the solution leaves problem 7 out
    assert "planning_problems" not in one and one["seed"] == 0
