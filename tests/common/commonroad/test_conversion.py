"""A planning problem as a scenario (`common/commonroad/conversion.py`) on a small scenario this test writes with
commonroad-io's own writer: a known road, obstacles and goal; `fcp convert`; a start after step 0. Runs where the
`[commonroad]` extra is installed (`.ci/run`: the `.venv-commonroad` venv, since commonroad-io pins protobuf 3.20.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.solution import CommonRoadSolutionReader
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.scenario.state import InitialState
from commonroad_helpers import DT, write_bay_goal, write_scenario

from cli.main import main
from common import commonroad
from common.frenet import ReferencePath
from common.scenario import load_scenario
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner

BACK = commonroad.EXTEND_BACK


def test_the_known_road_obstacles_and_goal_convert(small):
    conv = commonroad.convert(small)
    sc = conv.scenario
    ref = ReferencePath(sc.reference_path.waypoints)
    # the reference path: along the route, extended straight before its first point and after its last
    assert sc.reference_path.waypoints[0] == pytest.approx((-BACK, 0.0), abs=1e-6)
    assert sc.reference_path.waypoints[-1][0] == pytest.approx(200.0 + commonroad.EXTEND_AHEAD, abs=1e-6)
    assert (sc.ego.start.s, sc.ego.start.d, sc.ego.start.speed) == (pytest.approx(20.0 + BACK, abs=0.05),
                                                                    pytest.approx(0.0, abs=0.05), 8.0)
    # the road limits vary along s: two lanes up to x = 100, one after
    road = sc.road.limits()
    right, left = road.at(np.array([50.0, 150.0]) + BACK)
    np.testing.assert_allclose(right, [-1.75, -1.75], atol=0.05)
    np.testing.assert_allclose(left, [5.25, 1.75], atol=0.05)
    by_id = {o.id: o for o in sc.obstacles}  # ids 1 and 2 are the lanelets'
    parked, car, pedestrian = by_id["3"], by_id["4"], by_id["5"]
    assert (parked.kind, parked.pose.x, parked.pose.y, parked.size, parked.motion) == ("vehicle", 100.0, 0.0,
                                                                                        (4.5, 2.0), None)
    assert car.motion.type == "trajectory" and len(car.motion.states) == 41
    assert (car.motion.states[0].t, car.motion.states[-1].t) == (0.0, pytest.approx(4.0))
    assert car.motion.states[-1].x == pytest.approx(50.0) and car.motion.states[5].speed == 10.0
    assert (pedestrian.kind, pedestrian.size) == ("pedestrian", (0.6, 0.6))
    s_goal, _ = ref.to_frenet(np.array([[165.0, 0.0], [175.0, 0.0]]))
    assert (sc.goal.s, sc.goal.s_max) == (pytest.approx(s_goal[0], abs=0.05), pytest.approx(s_goal[1], abs=0.05))
    assert (sc.goal.time.lo, sc.goal.time.hi, sc.goal.speed.hi) == (0.0, pytest.approx(20.0), 20.0)
    assert sc.time_limit == pytest.approx(20.0)
    src = sc.source
    assert (src.planning_problem_id, src.dt, src.vehicle_type, src.benchmark_id) == (7, DT, 2, "ZAM_Fcp-1")
    vt = commonroad.vehicle_type(2)
    assert (sc.ego.vehicle.length, sc.ego.vehicle.lr) == (vt.length, vt.lr)
    # the normal braking envelope, and the type's a_max beside it for an emergency stop only
    assert (sc.ego.vehicle.max_decel, sc.ego.vehicle.physical_decel) == (8.0, vt.max_accel) and vt.max_accel > 8.0
    assert conv.warnings == []


def test_fcp_convert_writes_a_scenario_that_loads(small, tmp_path, capsys):
    out = tmp_path / "small.json"
    assert main(["convert", str(small), "-o", str(out)]) == 0
    loaded = load_scenario(out)
    assert loaded == commonroad.convert(small).scenario
    assert json.loads(out.read_text())["format"] == "fcp-scenario/2"
    assert "road limits at" in capsys.readouterr().out


def test_the_start_after_step_0_shifts_time_and_the_solution_starts_there(tmp_path):
    from commonroad.common.file_reader import CommonRoadFileReader


    single = tmp_path / "ZAM_Fcp-1_12_T-1.xml"
    write_scenario(single, goal_x=60.0, parked_x=150.0)
    cr, problems = CommonRoadFileReader(str(single)).open()
    (first,) = problems.planning_problem_dict.values()
    later = PlanningProblem(7, InitialState(position=np.array([20.0, 0.0]), orientation=0.0, velocity=8.0, time_step=5,
                                            yaw_rate=0.0, slip_angle=0.0), first.goal)
    xml = tmp_path / "ZAM_Fcp-1_13_T-1.xml"
    CommonRoadFileWriter(cr, PlanningProblemSet([later]), author="fcp tests", affiliation="", source="",
                         tags=set()).write_to_file(str(xml), OverwriteExistingFile.ALWAYS)
    sc = commonroad.convert(xml).scenario
    car = next(o for o in sc.obstacles if o.id == "4")  # at x = 10 + k m at step k: at 15 m at the start
    assert (car.motion.states[0].t, car.motion.states[0].x) == (0.0, pytest.approx(15.0))
    assert sc.goal.time.hi == pytest.approx(20.0 - 0.5) and sc.source.initial_time_step == 5
    sol = tmp_path / "s.xml"
    commonroad.write_solution(sc, run_closed_loop(sc, Planner.for_scenario(sc)).states, sol)
    (pps,) = CommonRoadSolutionReader.open(str(sol)).planning_problem_solutions
    assert pps.trajectory.initial_time_step == 5 and pps.trajectory.state_list[0].time_step == 5
    assert commonroad.check_solution(xml, sol)["valid"]


def test_a_goal_region_wholly_beside_the_road_is_named_with_its_offset(tmp_path):
    # a bay 20-33 m right of the road (the road: -1.75 to 5.25 m), the car to stand in it facing the road, as
    # ZAM_Loading_Bay's twelve goals: the ego drives the road, the goal keeps only its s-range
    bay = commonroad.convert(write_bay_goal(tmp_path, "bay", (60.0, -26.5), np.pi / 2)).warnings
    (line,) = [w for w in bay if w.startswith("goal.position")]
    assert "-33.0 to -20.0 m beside the path, off the road there (-1.8 to 5.3 m" in line
    # the same region across the right lane is on the road: no such line
    lane = commonroad.convert(write_bay_goal(tmp_path, "lane", (60.0, 0.0), np.pi / 2)).warnings
    assert not [w for w in lane if w.startswith("goal.position")]
