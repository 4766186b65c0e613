"""Small CommonRoad scenarios written with commonroad-io's own writer: a known road, obstacles and goal (shared by the
tests in tests/common/commonroad/ and tests/bench/test_commonroad_bench.py; import after
`pytest.importorskip("commonroad")`, or from tests/common/commonroad/, which is collected only with the extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from commonroad.common.file_reader import CommonRoadFileReader
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.util import Interval
from commonroad.geometry.shape import Circle, Rectangle
from commonroad.planning.goal import GoalRegion
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.prediction.prediction import TrajectoryPrediction
from commonroad.scenario.lanelet import Lanelet, LaneletNetwork
from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
from commonroad.scenario.scenario import Scenario as CrScenario
from commonroad.scenario.scenario import ScenarioID
from commonroad.scenario.state import CustomState, InitialState
from commonroad.scenario.traffic_sign import TrafficSign, TrafficSignElement, TrafficSignIDZamunda
from commonroad.scenario.trajectory import Trajectory

from tools import traffic_scenarios as ts

DT = 0.1


def _lanelet(lid: int, x0: float, x1: float, right: float, left: float, **adj) -> Lanelet:
    x = np.linspace(x0, x1, 21)
    return Lanelet(left_vertices=np.c_[x, np.full_like(x, left)], right_vertices=np.c_[x, np.full_like(x, right)],
                   center_vertices=np.c_[x, np.full_like(x, 0.5 * (left + right))], lanelet_id=lid, **adj)


def write_scenario(path, goal_x: float = 170.0, parked_x: float = 100.0,
                   speed_limits: dict[int, float] | None = None) -> None:
    """Two lanes along x; the left one (1.75 ≤ y ≤ 5.25) ends at x = 100, so the road narrows there.
    A parked car on the right lane, a car driving the left lane at 10 m/s, a pedestrian at the edge.
    `speed_limits`: a max-speed sign [m/s] on each lanelet named (1: the right lane, 2: the left)."""
    cr = CrScenario(dt=DT, scenario_id=ScenarioID(country_id="ZAM", map_name="Fcp", map_id=1))
    net = LaneletNetwork()
    net.add_lanelet(_lanelet(1, 0.0, 200.0, -1.75, 1.75, adjacent_left=2, adjacent_left_same_direction=True))
    net.add_lanelet(_lanelet(2, 0.0, 100.0, 1.75, 5.25, adjacent_right=1, adjacent_right_same_direction=True))
    for k, (lid, limit) in enumerate(sorted((speed_limits or {}).items())):
        sign = TrafficSign(900 + k, [TrafficSignElement(TrafficSignIDZamunda.MAX_SPEED, [str(limit)])], {lid},
                           np.array([1.0, -2.0 if lid == 1 else 6.0]))
        net.add_traffic_sign(sign, {lid})
    cr.add_objects(net)
    cr.add_objects(StaticObstacle(
        obstacle_id=cr.generate_object_id(), obstacle_type=ObstacleType.PARKED_VEHICLE,
        obstacle_shape=Rectangle(4.5, 2.0), initial_state=InitialState(
            position=np.array([parked_x, 0.0]), orientation=0.0, velocity=0.0, time_step=0)))
    states = [CustomState(position=np.array([10.0 + 1.0 * k, 3.5]), orientation=0.0, velocity=10.0, time_step=k)
              for k in range(1, 41)]
    cr.add_objects(DynamicObstacle(
        obstacle_id=cr.generate_object_id(), obstacle_type=ObstacleType.CAR, obstacle_shape=Rectangle(4.5, 1.8),
        initial_state=InitialState(position=np.array([10.0, 3.5]), orientation=0.0, velocity=10.0, time_step=0),
        prediction=TrajectoryPrediction(Trajectory(initial_time_step=1, state_list=states), Rectangle(4.5, 1.8))))
    cr.add_objects(StaticObstacle(
        obstacle_id=cr.generate_object_id(), obstacle_type=ObstacleType.PEDESTRIAN, obstacle_shape=Circle(0.3),
        initial_state=InitialState(position=np.array([150.0, -1.4]), orientation=0.0, velocity=0.0, time_step=0)))
    goal = GoalRegion([CustomState(position=Rectangle(10.0, 3.5, center=np.array([goal_x, 0.0])),
                                   time_step=Interval(0, 200), velocity=Interval(0.0, 20.0))])
    problem = PlanningProblem(7, InitialState(position=np.array([20.0, 0.0]), orientation=0.0, velocity=8.0,
                                              time_step=0, yaw_rate=0.0, slip_angle=0.0), goal)
    CommonRoadFileWriter(cr, PlanningProblemSet([problem]), author="fcp tests", affiliation="", source="",
                         tags=set()).write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def write_merge_scenario(path) -> None:
    """A two-lane road along x; the ego at x = 20 in the right lane at 25 m/s; a car 60 m ahead in its lane at
    the same speed, and one in the left lane 15 m behind, at the same speed, that merges in behind the ego
    over 3 s from t = 0.5 s (a recorded car does not react to the ego: slowing would be rear-ended)."""
    ts.write(path, "FcpMerge", ts.Spec([ts.Car(80.0, ts.constant(25.0), ts.constant(0.0)),
                                        ts.Car(5.0, ts.constant(25.0), ts.lane_change(0.5, 3.0, 3.5, 0.0))],
                                       ego_speed=25.0, goal_x=250.0, window=(0, 100), lanes=2, steps=100))


def write_cut_in_scenario(path) -> None:
    """A two-lane road along x; the ego at x = 20 in the right lane at 25 m/s; a car in the left lane 10 m
    ahead at 21 m/s changes into the ego's lane over 3.5 s from t = 0.5 s (heading ≤ 0.09 rad, within the
    lane-alignment tolerance: a lane change one frame's heading would not show), and drives on there."""
    ts.write(path, "FcpCutIn", ts.Spec([ts.Car(30.0, ts.constant(21.0), ts.lane_change(0.5, 3.5, 3.5, 0.0))],
                                       ego_speed=25.0, goal_x=250.0, window=(0, 150), lanes=2, steps=150))


def write_late_window_scenario(path) -> None:
    """A two-lane road along x; the ego at x = 20 at 25 m/s with a car 20 m behind it at the same speed, and a
    goal window (12-16 s) that cruising would reach 6 s early: slowing for it, the ego would be rear-ended."""
    ts.write(path, "FcpLate", ts.Spec([ts.Car(0.0, ts.constant(25.0), ts.constant(0.0)),
                                       ts.Car(80.0, ts.constant(25.0), ts.constant(0.0))],
                                      ego_speed=25.0, goal_x=250.0, window=(120, 160), lanes=2))


def write_corner_scenario(path) -> None:
    """One 7 m wide lanelet that turns left through a right angle at (50, 0) with a sharp corner in its centre
    line, as lanelets of real maps have where a lane widens: the ego at x = 10 at 5 m/s, the goal at (50, 45)."""
    def polyline(corner: tuple[float, float], y0: float, x_end: float) -> np.ndarray:
        leg1 = np.c_[np.linspace(0.0, corner[0], 26), np.full(26, y0)]
        leg2 = np.c_[np.full(26, x_end), np.linspace(corner[1], 60.0, 26)]
        return np.vstack([leg1, leg2[1:]])

    left, centre, right = polyline((46.5, 3.5), 3.5, 46.5), polyline((50.0, 0.0), 0.0, 50.0), \
        polyline((53.5, -3.5), -3.5, 53.5)
    cr = CrScenario(dt=DT, scenario_id=ScenarioID(country_id="ZAM", map_name="FcpCorner", map_id=1))
    net = LaneletNetwork()
    net.add_lanelet(Lanelet(left_vertices=left, right_vertices=right, center_vertices=centre, lanelet_id=1))
    cr.add_objects(net)
    goal = GoalRegion([CustomState(position=Rectangle(6.0, 6.0, center=np.array([50.0, 45.0]), orientation=np.pi / 2),
                                   time_step=Interval(0, 300))])
    problem = PlanningProblem(1, InitialState(position=np.array([10.0, 0.0]), orientation=0.0, velocity=5.0,
                                              time_step=0, yaw_rate=0.0, slip_angle=0.0), goal)
    CommonRoadFileWriter(cr, PlanningProblemSet([problem]), author="fcp tests", affiliation="", source="",
                         tags=set()).write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def write_two_problems(single: Path, path: Path) -> Path:
    """`write_scenario`'s file (at `single`, goal at 60 m, the parked car beyond it) with a second planning problem,
    id 9, 25 m ahead of the first and as fast (CommonRoad's checker counts a collision between the two egos too),
    written to `path`."""
    write_scenario(single, goal_x=60.0, parked_x=150.0)
    cr, problems = CommonRoadFileReader(str(single)).open()
    (first,) = problems.planning_problem_dict.values()
    second = PlanningProblem(9, InitialState(position=np.array([45.0, 0.0]), orientation=0.0, velocity=8.0,
                                             time_step=0, yaw_rate=0.0, slip_angle=0.0), first.goal)
    CommonRoadFileWriter(cr, PlanningProblemSet([first, second]), author="fcp tests", affiliation="", source="",
                         tags=set()).write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return path


def write_bay_goal(tmp_path: Path, name: str, center: tuple[float, float], orientation: float) -> Path:
    """`write_scenario`'s file with its goal replaced by a 13 × 0.15 m region at rest (a loading bay's: a line
    across the road's direction at `center`)."""
    from commonroad.common.util import AngleInterval

    single = tmp_path / f"{name}-single.xml"
    write_scenario(single, goal_x=60.0, parked_x=150.0)
    cr, problems = CommonRoadFileReader(str(single)).open()
    (first,) = problems.planning_problem_dict.values()
    goal = GoalRegion([CustomState(position=Rectangle(13.0, 0.15, center=np.array(center), orientation=orientation),
                                   orientation=AngleInterval(orientation - 0.005, orientation + 0.005),
                                   time_step=Interval(0, 200), velocity=Interval(0.0, 0.0))])
    problem = PlanningProblem(7, first.initial_state, goal)
    xml = tmp_path / f"{name}.xml"
    CommonRoadFileWriter(cr, PlanningProblemSet([problem]), author="fcp tests", affiliation="", source="",
                         tags=set()).write_to_file(str(xml), OverwriteExistingFile.ALWAYS)
    return xml

