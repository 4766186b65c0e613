"""Synthetic CommonRoad traffic scenarios: the families of highway traffic the six shared scenarios lack.

Written with commonroad-io's own writer (the `[commonroad]` extra), on a straight road of two or three
lanes along x (the right lane at y = 0, lanes 3.5 m apart), the ego at x = 20 in the right lane. Every
other car follows a given trajectory and does not react to the ego, as recorded traffic does not:

- `cutin_G{gap}_{v}_{T}`: a car in the left lane `gap` m ahead at v m/s changes into the ego's lane over
  T s from t = 0.5 s (ego at 25 m/s); 36 of them (gap 10-24 m, v 15-21 m/s, T 2.5-5 s);
- `lead_L1`…`lead_L8`: lead cars braking (to rest, hard, then on again), a cut-in that then brakes,
  a car passed in the next lane, one pulling in from the shoulder, a braking lead with a follower;
- `late_P1`…`late_P3`: a car 15-30 m behind the ego at its speed, and a goal window 4-6 s later than
  cruising would reach the goal;
- `stalled_S{x}_{behind}_{v}`: a parked car in the ego's lane at x, and a car coming up the next lane
  `behind` m behind the ego at v m/s (ego at 20 m/s); 24 of them.

    python -m tools.traffic_scenarios OUT_DIR
    fcp bench commonroad --scenarios OUT_DIR --planners fcp --json
"""

from __future__ import annotations

import argparse
import itertools
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DT = 0.1  # [s] the scenarios' time step
STEPS = 200  # [-] 20 s
LANE = 3.5  # [m] lane width

Profile = Callable[[float], float]


@dataclass(frozen=True)
class Car:
    """A car along x from x0 [m] at speed v(t) [m/s], its y(t) [m] given."""

    x0: float
    v: Profile
    y: Profile


@dataclass(frozen=True)
class Spec:
    """One scenario: the cars, the ego's speed [m/s], its goal (a 20 × 3.5 m region at goal_x [m] in its lane,
    within `window` [steps]), parked cars in its lane at `parked_x` [m], the lanes and the steps."""

    cars: Sequence[Car]
    ego_speed: float
    goal_x: float = 300.0
    window: tuple[int, int] = (0, STEPS)
    parked_x: Sequence[float] = ()
    lanes: int = 3
    steps: int = STEPS


def constant(c: float) -> Profile:
    return lambda t: c


def lane_change(t0: float, duration: float, y0: float, y1: float) -> Profile:
    """y(t) [m] of a smooth (quintic) lane change from y0 to y1 over `duration` [s] from t0 [s]."""
    def y_of(t: float) -> float:
        u = min(max((t - t0) / duration, 0.0), 1.0)
        return y0 + (y1 - y0) * (10 * u**3 - 15 * u**4 + 6 * u**5)
    return y_of


def braking(v0: float, t0: float, decel: float, v_min: float = 0.0, t_go: float | None = None,
            accel: float = 0.0, v_max: float = 30.0) -> Profile:
    """v(t) [m/s]: v0, from t0 braking at `decel` down to v_min; from t_go on gaining `accel` up to v_max."""
    def v_of(t: float) -> float:
        v = max(v0 - decel * max(t - t0, 0.0), v_min)
        if t_go is not None and t > t_go:
            v = min(v + accel * (t - t_go), v_max)
        return v
    return v_of


def trajectory_obstacle(cr: Any, xy: np.ndarray, obstacle_type: str = "CAR") -> None:
    """Add to scenario `cr` a car (4.6 × 1.9 m) at positions `xy` [m], one row per time step from 0; its
    orientation and speed follow from the positions."""
    from commonroad.geometry.shape import Rectangle
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    xs, ys = xy[:, 0], xy[:, 1]
    dx, dy = np.gradient(xs), np.gradient(ys)
    speed = np.hypot(dx, dy) / cr.dt
    yaw = np.arctan2(dy, dx)
    for k in range(1, len(yaw)):  # at rest the heading is kept, not arctan2(0, 0)
        if speed[k] < 1e-3:
            yaw[k] = yaw[k - 1]
    shape = Rectangle(4.6, 1.9)
    states = [CustomState(position=xy[k].copy(), orientation=float(yaw[k]), velocity=float(speed[k]), time_step=k)
              for k in range(1, len(xy))]
    cr.add_objects(DynamicObstacle(
        obstacle_id=cr.generate_object_id(), obstacle_type=ObstacleType[obstacle_type], obstacle_shape=shape,
        initial_state=InitialState(position=xy[0].copy(), orientation=float(yaw[0]), velocity=float(speed[0]),
                                   time_step=0),
        prediction=TrajectoryPrediction(Trajectory(initial_time_step=1, state_list=states), shape)))


def parked_car(cr: Any, xy: np.ndarray, yaw: float) -> None:
    """Add to scenario `cr` a parked car (4.6 × 1.9 m) at `xy` [m] heading `yaw` [rad]."""
    from commonroad.geometry.shape import Rectangle
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import InitialState

    cr.add_objects(StaticObstacle(
        obstacle_id=cr.generate_object_id(), obstacle_type=ObstacleType.PARKED_VEHICLE,
        obstacle_shape=Rectangle(4.6, 1.9),
        initial_state=InitialState(position=np.asarray(xy, dtype=float), orientation=float(yaw), velocity=0.0,
                                   time_step=0)))


def write_problem(path: Path, cr: Any, start: np.ndarray, yaw: float, speed: float, goal_center: np.ndarray,
                  goal_yaw: float, goal_size: tuple[float, float], window: tuple[int, int], author: str) -> None:
    """Write `cr` with one planning problem: the ego at `start` [m] heading `yaw` [rad] at `speed` [m/s], its goal
    a box `goal_size` (length, width) [m] at `goal_center` heading `goal_yaw`, within `window` [steps]."""
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Rectangle
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.state import CustomState, InitialState

    box = Rectangle(goal_size[0], goal_size[1], center=np.asarray(goal_center, dtype=float), orientation=goal_yaw)
    goal = GoalRegion([CustomState(position=box, time_step=Interval(*window))])
    problem = PlanningProblem(1, InitialState(position=np.asarray(start, dtype=float), orientation=float(yaw),
                                              velocity=float(speed), time_step=0, yaw_rate=0.0, slip_angle=0.0), goal)
    CommonRoadFileWriter(cr, PlanningProblemSet([problem]), author=author, affiliation="", source="synthetic",
                         tags=set()).write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def write(path: Path, name: str, spec: Spec) -> None:
    """One scenario file, `name` its map name (letters and digits)."""
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork
    from commonroad.scenario.scenario import Scenario, ScenarioID

    cr = Scenario(dt=DT, scenario_id=ScenarioID(country_id="ZAM", map_name=name, map_id=1))
    net = LaneletNetwork()
    x = np.linspace(0.0, 1000.0, 51)
    lanes, steps = spec.lanes, spec.steps
    for i in range(lanes):
        right, left = -0.5 * LANE + LANE * i, 0.5 * LANE + LANE * i
        adjacent: dict[str, int | bool] = {}
        if i + 1 < lanes:
            adjacent.update(adjacent_left=i + 2, adjacent_left_same_direction=True)
        if i > 0:
            adjacent.update(adjacent_right=i, adjacent_right_same_direction=True)
        net.add_lanelet(Lanelet(
            left_vertices=np.c_[x, np.full_like(x, left)], right_vertices=np.c_[x, np.full_like(x, right)],
            center_vertices=np.c_[x, np.full_like(x, 0.5 * (left + right))], lanelet_id=i + 1, **adjacent))
    cr.add_objects(net)
    t = DT * np.arange(steps + 1)
    for car in spec.cars:
        v = np.array([car.v(tt) for tt in t])
        xs = car.x0 + np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)]
        trajectory_obstacle(cr, np.c_[xs, [car.y(tt) for tt in t]])
    for px in spec.parked_x:
        parked_car(cr, np.array([px, 0.0]), 0.0)
    write_problem(path, cr, np.array([20.0, 0.0]), 0.0, spec.ego_speed, np.array([spec.goal_x, 0.0]), 0.0,
                  (20.0, LANE), spec.window, "fcp tools.traffic_scenarios")


def families() -> dict[str, Spec]:
    """Scenario name → its spec."""
    out: dict[str, Spec] = {}
    for gap, v, duration in itertools.product([10, 14, 18, 24], [15, 18, 21], [2.5, 3.5, 5.0]):
        out[f"cutin_G{gap}_{v}_{duration}"] = Spec(
            [Car(20.0 + gap, constant(float(v)), lane_change(0.5, duration, LANE, 0.0))], ego_speed=25.0)
    leads = {
        "L1": (25.0, [Car(50.0, braking(25.0, 2.0, 4.0), constant(0.0))]),  # brakes to rest at 4 m/s²
        "L2": (20.0, [Car(45.0, braking(20.0, 1.0, 6.0, 5.0, 5.0, 1.5, 20.0), constant(0.0))]),  # hard, then on
        "L3": (25.0, [Car(35.0, braking(25.0, 1.0, 3.0, 10.0), constant(0.0))]),  # 0.6 s ahead, brakes
        "L4": (15.0, [Car(60.0, braking(15.0, 2.0, 2.0, 0.0, 12.0, 1.5, 15.0), constant(0.0))]),  # stop and go
        "L5": (25.0, [Car(55.0, braking(25.0, 2.0, 3.0, 12.0), constant(0.0)),  # brakes, a car following the ego
                      Car(5.0, constant(25.0), constant(0.0))]),
        "L6": (25.0, [Car(50.0, braking(22.0, 3.0, 3.0, 10.0), lane_change(0.5, 3.0, LANE, 0.0))]),  # cut-in, brakes
        "L7": (25.0, [Car(40.0, constant(18.0), constant(LANE)), Car(150.0, constant(22.0), constant(0.0))]),
        "L8": (20.0, [Car(60.0, lambda t: 3.0 + 1.0 * t, lane_change(0.0, 3.0, -3.0, 0.0))]),  # from the shoulder
    }
    for name, (v0, cars) in leads.items():
        out[f"lead_{name}"] = Spec(cars, ego_speed=v0)
    for name, behind, window in [("P1", 20.0, (120, 160)), ("P2", 30.0, (100, 140)), ("P3", 15.0, (90, 110))]:
        out[f"late_{name}"] = Spec([Car(20.0 - behind, constant(25.0), constant(0.0)),
                                    Car(80.0, constant(25.0), constant(0.0))], ego_speed=25.0, goal_x=250.0,
                                   window=window)
    for x, behind, speed in itertools.product([60.0, 80.0, 100.0], [10.0, 20.0, 34.0, 50.0], [26.0, 30.0]):
        out[f"stalled_S{int(x)}_{int(behind)}_{int(speed)}"] = Spec(
            [Car(20.0 - behind, constant(speed), constant(LANE))], ego_speed=20.0, parked_x=[x])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.traffic_scenarios", description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="directory to write the CommonRoad XML files into")
    parser.add_argument("--only", default="", help="write only the scenarios whose name starts with this")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    chosen = {n: spec for n, spec in families().items() if n.startswith(args.only)}
    for n, spec in chosen.items():
        map_name = re.sub(r"[^A-Za-z0-9]", "", n.replace(".", "p"))  # CommonRoad ids: letters and digits
        write(args.out / f"ZAM_{map_name}-1_1_T-1.xml", map_name, spec)
    print(f"{len(chosen)} scenarios in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
