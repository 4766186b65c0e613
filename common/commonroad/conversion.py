"""One planning problem → one `fcp-scenario/2` drive along one reference path (`convert`; `convert_all`: every
problem of the file, each its own drive).

Time runs from the planning problem's initial time step (t = 0 there). A value of the initial state given as an
interval (a position as a shape, an orientation as an angle interval) is its interval's centre; a missing
orientation is the path's at the start, a missing velocity 0. What one reference path cannot hold (a lane change on
the route, traffic outside the projection domain, traffic lights, a goal orientation the path does not meet, a
shape that is no box, an interval taken at its centre) is named, one line each, in `Conversion.warnings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.commonroad.goal import goal_region
from common.commonroad.obstacles import scenario_obstacles
from common.commonroad.reader import read
from common.commonroad.road import (
    extended,
    lane_width,
    reference_route,
    road_area,
    road_lanelets,
    road_profile,
    speed_limit,
)
from common.commonroad.values import number, position, time_step
from common.commonroad.vehicle_types import DEFAULT_VEHICLE_TYPE, VehicleType, vehicle_type
from common.frenet import ReferencePath, wrap_angle
from common.scenario import FORMAT, Scenario, ScenarioError, parse_scenario


@dataclass
class Conversion:
    """A converted planning problem: the scenario and what it could not represent (one line each)."""

    scenario: Scenario
    warnings: list[str] = field(default_factory=list)


def convert(path: str | Path, planning_problem_id: int | None = None,
            vehicle_type_id: int = DEFAULT_VEHICLE_TYPE) -> Conversion:
    """The CommonRoad file's planning problem (the first, unless named) as an `fcp-scenario/2` scenario; a file
    with more problems names them in a warning (`convert_all` converts them all)."""
    (conversion,) = convert_all(path, planning_problem_id, vehicle_type_id, first_only=planning_problem_id is None)
    return conversion


def convert_all(path: str | Path, planning_problem_id: int | None = None,
                vehicle_type_id: int = DEFAULT_VEHICLE_TYPE, first_only: bool = False) -> list[Conversion]:
    """Every planning problem of the file in id order (only the one named, or only the first with `first_only`),
    each as an `fcp-scenario/2` scenario; ScenarioError naming the file, the problem and the field."""
    p = Path(path)
    cr, problems = read(p)
    ids = sorted(int(i) for i in problems.planning_problem_dict)  # as planning_problem_ids has them
    if not ids:
        raise ScenarioError(f"{p}: planning_problem: the file has none")
    if planning_problem_id is not None and planning_problem_id not in ids:
        raise ScenarioError(f"{p}: planning_problem: no id {planning_problem_id} (the file has {ids})")
    chosen = [planning_problem_id] if planning_problem_id is not None else ids[:1] if first_only else ids
    out = []
    for pp_id in chosen:
        label = f"{p}" if len(ids) == 1 else f"{p}: planning problem {pp_id}"
        try:
            conversion = _convert(cr, problems.planning_problem_dict[pp_id], p, label, vehicle_type(vehicle_type_id))
        except ScenarioError as err:
            text = str(err)
            raise ScenarioError(text if text.startswith(label) else f"{label}: {text}") from None
        if first_only and len(ids) > 1:
            conversion.warnings.insert(0, f"planning_problem: {len(ids)} in the file ({ids}), only {pp_id} is "
                                       "converted (--planning-problem ID names another; fcp sim drives them all)")
        out.append(conversion)
    return out


def _convert(cr: Any, problem: Any, p: Path, label: str, veh: VehicleType) -> Conversion:
    warn: list[str] = []
    pp_id = int(problem.planning_problem_id)
    init = problem.initial_state
    k0 = time_step(init.time_step, "initial_state.time_step", warn)
    xy = position(getattr(init, "position", None), "initial_state.position", warn)
    yaw0 = number(getattr(init, "orientation", None), "initial_state.orientation", warn)
    speed0 = number(getattr(init, "velocity", None), "initial_state.velocity", warn)
    route = reference_route(cr, problem, xy, yaw0, speed0, k0)
    if route.num_lane_change_actions:
        warn.append(f"route: {route.num_lane_change_actions} lane change(s) on the route (lanelets "
                    f"{list(route.lanelet_ids)}); driven as one reference path through them")
    waypoints = extended(np.asarray(route.reference_path, dtype=float))
    ref = ReferencePath(waypoints)
    area = road_area(road_lanelets(cr.lanelet_network, list(route.lanelet_ids)))
    profile = road_profile(ref, area)
    if cr.lanelet_network.traffic_lights:
        warn.append(f"traffic_lights: {len(cr.lanelet_network.traffic_lights)} in the map, not represented "
                    "(the planner does not stop for them)")

    s0, d0 = (float(v) for v in ref.to_frenet(xy))
    if yaw0 is None:
        warn.append("initial_state.orientation: not given, the path's heading at the start taken")
    heading0 = 0.0 if yaw0 is None else float(wrap_angle(float(ref.frenet_heading(yaw0, s0))))
    if speed0 is None:
        warn.append("initial_state.velocity: not given, the start taken at rest")
    speed0 = max(0.0, speed0 or 0.0)
    obstacles = scenario_obstacles(cr, k0, ref, area, warn)
    goal, horizon = goal_region(problem, ref, s0, k0, cr.dt, warn, profile)
    limit = speed_limit(cr.lanelet_network, list(route.lanelet_ids))
    cruise = _cruise(goal, speed0, veh, limit)

    right = [r for r in profile[1]]
    left = [v for v in profile[2]]
    data = {
        "format": FORMAT,
        "name": str(cr.scenario_id)[:200],
        "description": f"CommonRoad {cr.scenario_id}, planning problem {pp_id}, converted by fcp",
        "reference_path": {"waypoints": waypoints.tolist()},
        "road": {"right_limit": min(right), "left_limit": max(left), "lane_width": lane_width(cr, route),
                 "profile": {"s": profile[0], "right": right, "left": left}},
        "ego": {"start": {"s": s0, "d": d0, "heading": heading0, "speed": min(speed0, veh.max_speed)},
                "vehicle": {"length": veh.length, "width": veh.width, "lf": veh.lf, "lr": veh.lr,
                            "max_steer": min(veh.max_steer, 1.2), "max_speed": min(veh.max_speed, 100.0),
                            "max_accel": 2.5, "max_decel": 8.0,
                            # the type's a_max (KS's bound on |a|): the emergency stop's physical envelope
                            "physical_decel": max(min(veh.max_accel, 20.0), 8.0)},
                "cruise_speed": cruise},
        "obstacles": obstacles,
        "perception": {"rate_hz": 1.0 / cr.dt, "range": 100.0},
        "goal": goal,
        "time_limit": horizon,
        "source": {"format": "commonroad", "file": str(p), "benchmark_id": str(cr.scenario_id)[:200],
                   "planning_problem_id": pp_id, "dt": float(cr.dt), "vehicle_type": veh.id,
                   "steer_rate_max": veh.steer_rate_max, "initial_time_step": k0},
    }
    return Conversion(parse_scenario(data, label), warn)


def _cruise(goal: dict[str, Any], speed0: float, veh: VehicleType, limit: float | None = None) -> float:
    """The desired speed: the road's speed limit on the route (`speed_limit`) where the map sets one — the
    speed a driver keeps to on a free road, whatever the speed the file starts the ego at — else the start's
    (the traffic's); inside the goal's speed interval, at least 1 m/s."""
    v = limit if limit is not None else speed0 if speed0 > 1.0 else 8.0
    if "speed" in goal:
        v = min(max(v, goal["speed"]["lo"]), goal["speed"]["hi"]) if goal["speed"]["hi"] > 0 else v
    return float(min(max(v, 1.0), veh.max_speed, 100.0))

