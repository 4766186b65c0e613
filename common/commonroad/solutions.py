"""Driven trajectories → CommonRoad solutions, and CommonRoad's own checker on them.

`write_solutions` puts every planning problem's drive in one solution file, as CommonRoad's checker wants every
problem solved; `check_solution` is the checker's verdict (goal, collision, road boundary, feasibility, cost).
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from common.commonroad.reader import read
from common.scenario import Scenario


def ks_states(scenario: Scenario, states: np.ndarray) -> list[Any]:
    """The driven trajectory as CommonRoad KS states at the scenario's time step.

    `states` rows: t [s], x, y [m] (the centre, the simulated car's reference point), yaw [rad],
    speed [m/s], steering angle δ [rad]. The simulated car is a kinematic bicycle about its centre with
    ℓr = the vehicle type's b, so its rear axle moves as the KS model's does, at v·cos β with β =
    atan(ℓr/(ℓf+ℓr)·tan δ), and CommonRoad's KS position (rear axle + b along the heading) is the centre.
    """
    from commonroad.scenario.state import KSState

    src = scenario.source
    if src is None:
        raise ValueError("a CommonRoad solution needs a converted scenario (its source block)")
    t = states[:, 0] - states[0, 0]
    steps = np.arange(0, math.floor(t[-1] / src.dt + 1e-6) + 1)
    ts = steps * src.dt
    veh = scenario.ego.vehicle
    yaw = np.interp(ts, t, np.unwrap(states[:, 3]))
    steer = np.interp(ts, t, states[:, 5])
    beta = np.arctan(veh.lr / veh.wheelbase * np.tan(steer))
    speed = np.interp(ts, t, states[:, 4]) * np.cos(beta)
    x, y = np.interp(ts, t, states[:, 1]), np.interp(ts, t, states[:, 2])
    k0 = src.initial_time_step
    return [KSState(position=np.array([x[k], y[k]]), steering_angle=float(steer[k]), velocity=float(speed[k]),
                    orientation=float(yaw[k]), time_step=k0 + int(steps[k])) for k in range(len(steps))]


def write_solution(scenario: Scenario, states: np.ndarray, out: str | Path, computation_time: float | None = None,
                   cost_function: str = "JB1") -> None:
    """A CommonRoad solution file of one drive (`write_solutions`)."""
    write_solutions([(scenario, states)], out, computation_time, cost_function)


def write_solutions(drives: Sequence[tuple[Scenario, np.ndarray]], out: str | Path,
                    computation_time: float | None = None, cost_function: str = "JB1") -> None:
    """One CommonRoad solution file holding each drive (scenario converted from one planning problem, its states)
    as that problem's solution: KS model, the scenario's time step, the vehicle type of the ego; the cost function
    it is scored with is JB1 (jerk), the reactive planner's, unless named."""
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
    )
    from commonroad.common.solution import VehicleType as CrVehicleType
    from commonroad.scenario.trajectory import Trajectory

    if not drives:
        raise ValueError("a CommonRoad solution needs at least one drive")
    solutions = []
    for scenario, states in drives:
        src = scenario.source
        ks = ks_states(scenario, states)  # raises for a scenario that was not converted
        assert src is not None
        solutions.append(PlanningProblemSolution(
            planning_problem_id=src.planning_problem_id, vehicle_model=VehicleModel.KS,
            vehicle_type=CrVehicleType(src.vehicle_type), cost_function=CostFunction[cost_function],
            trajectory=Trajectory(initial_time_step=ks[0].time_step, state_list=ks)))
    first = drives[0][0].source
    assert first is not None
    cr, _ = read(first.file)
    solution = Solution(cr.scenario_id, solutions, computation_time=computation_time)
    p = Path(out)
    CommonRoadSolutionWriter(solution).write_to_file(output_path=str(p.parent or "."), filename=p.name, overwrite=True)


def check_solution(scenario_file: str | Path, solution_file: str | Path) -> dict[str, Any]:
    """CommonRoad's own verdict on a solution file: `valid_solution`, and which check failed.

    Keys: valid, goal_reached, collision (with an obstacle), off_road (a lanelet-boundary collision; None where
    the checker cannot build the road boundary of the map, see `endless_lane_section`, or fails building it,
    and then valid is False),
    feasible (the KS transitions), cost (the solution's cost function, None where it cannot be
    evaluated), cost_function, message (the first failure, empty when valid)."""
    from commonroad.common.solution import CommonRoadSolutionReader
    from commonroad_dc.feasibility import solution_checker as sc

    cr, problems = read(scenario_file)
    solution = CommonRoadSolutionReader.open(str(solution_file))
    out: dict[str, Any] = {"valid": False, "goal_reached": False, "collision": False, "off_road": False,
                           "feasible": False, "cost": None, "cost_function": solution.cost_ids[0], "message": ""}
    messages: list[str] = []
    raised: dict[str, Exception] = {}

    def check(name: str, fn: Any) -> Any:
        try:
            with warnings.catch_warnings(), _stdout_to_stderr():
                warnings.simplefilter("ignore")
                return fn()
        except Exception as err:  # noqa: BLE001 — the checker raises its exceptions instead of returning False
            messages.append(f"{name}: {type(err).__name__}: {err}".replace("\n", " "))
            raised[name] = err
            return None

    out["goal_reached"] = bool(check("goal_reached", lambda: sc.goal_reached(cr, problems, solution)))
    out["collision"] = check("obstacle_collision", lambda: sc.obstacle_collision(cr, problems, solution)) is None
    looping = endless_lane_section(cr.lanelet_network)
    if looping is None:
        out["off_road"] = check("boundary_collision", lambda: sc.boundary_collision(cr, problems, solution)) is None
        if out["off_road"] and not isinstance(raised["boundary_collision"], sc.CollisionException):
            out["off_road"] = None  # the checker failed on the map (e.g. its triangulation), it found no collision
    else:  # the checker's road boundary would never be built (valid_solution builds it too)
        out["off_road"] = None
        messages.append(f"boundary_collision: not checked: lanelet {looping}'s neighbours form a loop, on which "
                        "commonroad-drivability-checker's road boundary construction does not end")
    feasible = check("feasibility", lambda: sc.solution_feasible(solution, cr.dt, problems))
    out["feasible"] = bool(feasible) and all(r[0] for r in feasible.values())
    if feasible is not None and not out["feasible"]:
        messages.append("feasibility: a KS transition is not feasible")
    if looping is None:
        valid = check("valid_solution", lambda: sc.valid_solution(cr, problems, solution))
        out["valid"] = bool(valid and valid[0])
    out["cost"] = _cost(cr, problems, solution)
    out["message"] = messages[0] if messages else ""
    return out


@contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """File descriptor 1 onto 2 for a while: the road-boundary triangulation (the C library `triangle`) prints
    its internal errors to stdout, into a `--json` result."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def endless_lane_section(network: Any) -> int | None:
    """A lanelet from which commonroad-drivability-checker's lane-section walk (boundary/lanelet_bounds.py:
    to the rightmost neighbour, then leftwards, each step turning round where the neighbour runs the other way)
    never ends, because the neighbours form a loop (seen on rounD's DEU_Neuweiler map); None if none does."""
    for lanelet in network.lanelets:
        current, direction = lanelet, True
        for rightwards in (True, False):
            seen: set[tuple[int, bool]] = set()
            while True:
                to_right = rightwards == direction  # the walk's side, in this lanelet's own direction
                nxt = current.adj_right if to_right else current.adj_left
                if nxt is None:
                    break
                if (current.lanelet_id, direction) in seen:
                    return int(lanelet.lanelet_id)
                seen.add((current.lanelet_id, direction))
                same = current.adj_right_same_direction if to_right else current.adj_left_same_direction
                direction = direction == same
                current = network.find_lanelet_by_id(nxt)
                if current is None:  # a dangling id: the checker fails there, it does not loop
                    break
            if current is None:
                break
    return None


def _cost(cr: Any, problems: Any, solution: Any) -> float | None:
    try:
        from commonroad_dc.costs.evaluation import CostFunctionEvaluator

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            evaluator = CostFunctionEvaluator.init_from_solution(solution)
            return float(sum(evaluator.evaluate_pp_solution(cr, problems.planning_problem_dict[pps.planning_problem_id],
                                                            pps.trajectory).total_costs
                             for pps in solution.planning_problem_solutions))
    except Exception:  # noqa: BLE001 — the cost needs a route match the evaluator may not find
        return None
