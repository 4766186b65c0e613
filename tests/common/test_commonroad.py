"""CommonRoad import and solutions (`common/commonroad.py`) on a small scenario this test writes with
commonroad-io's own writer: a known road, obstacles and goal. Runs where the `[commonroad]` extra is
installed (`.ci/run`: the `.venv-commonroad` venv, since commonroad-io pins protobuf 3.20.2)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad")
pytest.importorskip("commonroad_route_planner")
pytest.importorskip("commonroad_dc")

from commonroad.common.solution import CommonRoadSolutionReader, VehicleModel, VehicleType

sys.path.insert(0, str(Path(__file__).resolve().parent))
from commonroad_helpers import (
    DT,
    write_corner_scenario,
    write_cut_in_scenario,
    write_late_window_scenario,
    write_merge_scenario,
    write_scenario,
)

from cli.main import main
from common import commonroad
from common.frenet import ReferencePath
from common.scenario import ScenarioError, load_scenario
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner

BACK = commonroad.EXTEND_BACK


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("cr") / "ZAM_Fcp-1_1_T-1.xml"
    write_scenario(path)
    return path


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
    assert conv.warnings == []


def test_the_cruise_speed_is_the_routes_lowest_speed_limit_where_the_map_sets_one(tmp_path):
    # the ego starts at 8 m/s; a sign on its lane (the route) sets 14 m/s and one on the lane beside it 5 m/s: the
    # driver keeps to its own lane's limit, not to the start's speed nor to a limit the route does not take
    path = tmp_path / "ZAM_FcpLimit-1_1_T-1.xml"
    write_scenario(path, speed_limits={1: 14.0, 2: 5.0})
    sc = commonroad.convert(path).scenario
    assert (sc.ego.start.speed, sc.ego.cruise_speed) == (8.0, 14.0)
    # no sign on the route: the start's speed (the traffic's), as before
    write_scenario(path, speed_limits={2: 5.0})
    assert commonroad.convert(path).scenario.ego.cruise_speed == 8.0


def test_a_sharp_corner_of_the_lane_centre_is_rounded_and_the_road_stops_short_of_the_bends_centre(tmp_path):
    # a centre line that turns through 90° in one vertex (radius 0) as real maps' lanelets do where a lane
    # widens: followed as it is, the inside of the corner has no single (s, d), and the ego, seen beside a car
    # there in Frenet coordinates, drove into it (inD's DEU_AachenUniTemplergraben, tools/map_scenarios)
    xml = tmp_path / "ZAM_FcpCorner-1_1_T-1.xml"
    write_corner_scenario(xml)
    sc = commonroad.convert(xml).scenario
    ref = ReferencePath(sc.reference_path.waypoints)
    kappa = ref.curvature(np.arange(0.0, ref.length, 0.1))
    assert 1.0 / np.abs(kappa).max() > 0.6 * commonroad.MIN_RADIUS
    profile = sc.road.profile
    s, right, left = (np.asarray(v) for v in (profile.s, profile.right, profile.left))
    for d in (right, left):  # every point of the road's edge has one (s, d): mapped there and back, it stays
        back_s, back_d = ref.to_frenet(ref.to_cartesian(s, d))
        np.testing.assert_allclose(np.c_[back_s, back_d], np.c_[s, d], atol=1e-3)
    corner_s = float(ref.to_frenet(np.array([50.0, 0.0]))[0])
    at_corner = np.abs(s - corner_s) < 2.0
    assert (left[at_corner] < 0.9 / kappa.max()).all()  # the inside, held short of the centre (0.8 where sampled)
    assert (right[at_corner] < -3.4).all()  # the outside keeps the lane
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert outcome.report.reached_goal and not outcome.report.collision


def test_a_missing_or_broken_file_names_the_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"nothere\.xml: cannot read"):
        commonroad.convert(tmp_path / "nothere.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<commonRoad><garbage")
    with pytest.raises(ScenarioError, match=r"bad\.xml: not a CommonRoad scenario"):
        commonroad.convert(bad)
    assert main(["plan", "--scenario", str(bad)]) == 2


def test_fcp_convert_writes_a_scenario_that_loads(small, tmp_path, capsys):
    out = tmp_path / "small.json"
    assert main(["convert", str(small), "-o", str(out)]) == 0
    loaded = load_scenario(out)
    assert loaded == commonroad.convert(small).scenario
    assert json.loads(out.read_text())["format"] == "fcp-scenario/2"
    assert "road limits at" in capsys.readouterr().out


def test_a_trajectory_obstacle_of_the_file_moves_as_given_in_the_closed_loop(small):
    from simulation.world import World

    world = World(commonroad.convert(small).scenario)
    world.step(1.0)
    car = next(o for o in world.true_obstacles() if o.id == "4")
    assert (car.x, car.y) == (pytest.approx(20.0), pytest.approx(3.5))
    world.step(3.5)
    assert "4" not in {o.id for o in world.true_obstacles()}  # its trajectory ended at 4 s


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


def test_a_car_merging_in_behind_and_a_lead_car_at_the_ego_speed_leave_the_ego_at_its_speed(tmp_path):
    # neither is met on the way (the lead car stays 60 m ahead, the merger behind): no swerve, no slowing,
    # so the merger that does not react to the ego never runs into it
    xml = tmp_path / "ZAM_FcpMerge-1_1_T-1.xml"
    write_merge_scenario(xml)
    sc = commonroad.convert(xml).scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert not outcome.report.collision and outcome.report.reached_goal
    speed, y = outcome.states[:, 4], outcome.states[:, 2]
    assert speed.min() > 24.0 and np.abs(y).max() < 0.3, (speed.min(), np.abs(y).max())


def test_a_car_cutting_in_ahead_is_braked_for_in_time_and_then_followed(tmp_path):
    # its heading stays within the lane-alignment tolerance: the lateral speed measured over frames shows
    # the lane change (before, the ego saw it only once the car was in its lane, and it collided); once in
    # the lane the car is followed, not stopped behind (before, the yield held turned into a stop to rest)
    xml = tmp_path / "ZAM_FcpCutIn-1_1_T-1.xml"
    write_cut_in_scenario(xml)
    sc = commonroad.convert(xml).scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert not outcome.report.collision and outcome.report.reached_goal
    speed = outcome.states[:, 4]
    assert speed.min() > 10.0, speed.min()


def test_a_goal_window_does_not_slow_the_ego_below_the_speed_of_a_car_following_it(tmp_path):
    # the pace of a late window (12-16 s, 6 s after cruising would arrive) would slow the ego to about 15 m/s;
    # the car 20 m behind at 25 m/s does not brake (recorded traffic): once it closes in, the ego keeps its speed
    xml = tmp_path / "ZAM_FcpLate-1_1_T-1.xml"
    write_late_window_scenario(xml)
    sc = commonroad.convert(xml).scenario
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert not outcome.report.collision
    assert outcome.states[:, 4].min() > 20.0, outcome.states[:, 4].min()


@pytest.mark.parametrize("seed", [0, 1])
def test_a_parked_car_with_a_faster_car_coming_up_the_next_lane_is_not_swerved_into_it_under_noise(tmp_path, seed):
    # the ego at 20 m/s, a parked car 40 m ahead in its lane, a car at 26 m/s 34 m behind in the next lane
    # (tools/traffic_scenarios' stalled_S60_34_26), perception noise σ 0.1 m / 0.02 rad: the yield to that car
    # comes too late to stop before the swerve round the parked car enters its lane; before, the ego braked
    # along the swerve into the car's side in both seeds, now it brakes in its lane (`plan_speed`, keep-out)
    from tools import traffic_scenarios

    xml = tmp_path / "ZAM_stalledS603426-1_1_T-1.xml"
    traffic_scenarios.write(xml, "stalledS603426", traffic_scenarios.families()["stalled_S60_34_26"])
    sc = commonroad.convert(xml).scenario
    noise = {"position_noise_std": 0.1, "heading_noise_std": 0.02}
    sc = sc.model_copy(update={"perception": sc.perception.model_copy(update=noise)})
    outcome = run_closed_loop(sc, Planner.for_scenario(sc), seed=seed)
    assert not outcome.report.collision


def test_fcp_sim_writes_the_solution_and_commonroads_verdict(tmp_path, capsys):
    xml = tmp_path / "ZAM_Fcp-1_3_T-1.xml"
    write_scenario(xml, goal_x=60.0, parked_x=150.0)
    report, sol = tmp_path / "r.json", tmp_path / "s.xml"
    assert main(["sim", "--scenario", str(xml), "--report", str(report), "--solution", str(sol), "--quiet"]) == 0
    verdict = json.loads(report.read_text())["commonroad"]
    assert verdict["valid"] and verdict["solution"] == str(sol) and sol.is_file()
    assert "valid_solution=True" in capsys.readouterr().out


def test_a_map_whose_neighbours_loop_is_named_and_its_solution_checked_without_the_road_boundary(tmp_path):
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile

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
