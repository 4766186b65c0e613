"""CommonRoad scenarios → `fcp-scenario/2`, and driven trajectories → CommonRoad solutions.

Needs the optional extra (`pip install -e ".[commonroad]"`: commonroad-io, commonroad-route-planner,
commonroad-drivability-checker). Nothing imports this module at its own import time: `common/usage.py`
loads it for a `.xml` scenario, `fcp convert` and `fcp bench commonroad` when they run.

One planning problem becomes one drive along one reference path:

- the reference path is commonroad-route-planner's through the lanelet network, its kinks rounded to a
  radius of at least `MIN_RADIUS` (lanelet centre lines of real maps jog where a lane widens or a bay
  starts, down to radii under 1 m), extended straight at both ends (`EXTEND_BACK`, `EXTEND_AHEAD`) so the
  start never sits on its first point;
- the road limits along s are where the normal to the path at each station leaves the union of the
  route's lanelets and their neighbours in either direction (same- and opposite-direction lanes), and on
  the inside of a bend at most `CENTRE_FRACTION` of the way to its centre of curvature: beyond it the
  normals cross, a point has no single (s, d), and a corridor there lets the ego overlap what it sees
  beside it in Frenet coordinates;
- static obstacles keep their pose and box, dynamic ones their given states over time (CommonRoad's
  rule: in the scene from the first to the last state); pedestrians stay pedestrians;
- the goal is the s-range its position covers on the path, its time window and speed interval.

What one reference path cannot hold (a lane change on the route, traffic outside the projection
domain, traffic lights, a goal orientation the path does not meet, a shape that is no box) is named,
one line each, in `Conversion.warnings`.
"""

from __future__ import annotations

import math
import os
import sys
import warnings as _warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.frenet import ReferencePath, wrap_angle
from common.scenario import FORMAT, Scenario, ScenarioError, parse_scenario

with _warnings.catch_warnings():
    _warnings.simplefilter("ignore")  # the CommonRoad packages warn about optional dependencies at import
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.util import AngleInterval, Interval
    from commonroad.geometry.shape import Circle, Polygon, Rectangle, Shape, ShapeGroup
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle

EXTEND_BACK = 30.0  # [m] of straight reference path added before the route's first point
EXTEND_AHEAD = 60.0  # [m] added after its last point
STATION_STEP = 1.0  # [m] between the stations of the road profile
RESAMPLE_STEP = 1.0  # [m] between the waypoints written
MIN_RADIUS = 4.0  # [m] the reference path's least radius: below a tight urban corner's (6-10 m), so only kinks move
CENTRE_FRACTION = 0.8  # [-] of the radius 1/κ inside a bend the road limits reach at most
BEND_WINDOW = 5.0  # [m] along s either side of a station whose sharpest bend sets that station's limit
DOMAIN_MARGIN = 30.0  # [m] |d| beyond which an obstacle state lies outside the path's projection domain
DEFAULT_VEHICLE_TYPE = 2  # BMW 320i, the type of most CommonRoad benchmark ids (KS2, ST2, …)
PEDESTRIAN_TYPES = {ObstacleType.PEDESTRIAN}


@dataclass(frozen=True)
class VehicleType:
    """A CommonRoad vehicle type's parameters (commonroad-vehicle-models): sizes [m], limits [rad, m/s, m/s²]."""

    id: int
    name: str
    length: float
    width: float
    lf: float  # centre to front axle a [m]
    lr: float  # centre to rear axle b [m]
    max_steer: float
    steer_rate_max: float
    max_speed: float
    max_accel: float


def vehicle_type(type_id: int) -> VehicleType:
    """Parameters of CommonRoad vehicle type 1 (Ford Escort), 2 (BMW 320i), 3 (VW Vanagon) or 4 (truck)."""
    from vehiclemodels import parameters_vehicle1, parameters_vehicle2, parameters_vehicle3, parameters_vehicle4

    makers = {1: ("FORD_ESCORT", parameters_vehicle1.parameters_vehicle1),
              2: ("BMW_320i", parameters_vehicle2.parameters_vehicle2),
              3: ("VW_VANAGON", parameters_vehicle3.parameters_vehicle3),
              4: ("SEMI_TRAILER_TRUCK", parameters_vehicle4.parameters_vehicle4)}
    if type_id not in makers:
        raise ValueError(f"vehicle type {type_id}: CommonRoad has types 1 to 4")
    name, make = makers[type_id]
    p = make()
    return VehicleType(id=type_id, name=name, length=float(p.l), width=float(p.w), lf=float(p.a), lr=float(p.b),
                       max_steer=float(p.steering.max), steer_rate_max=float(p.steering.v_max),
                       max_speed=float(p.longitudinal.v_max), max_accel=float(p.longitudinal.a_max))


@dataclass
class Conversion:
    """A converted planning problem: the scenario and what it could not represent (one line each)."""

    scenario: Scenario
    warnings: list[str] = field(default_factory=list)


def read(path: str | Path) -> tuple[Any, Any]:
    """(CommonRoad scenario, planning problem set) of an XML file; ScenarioError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"{p}: cannot read (no such file)")
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            return CommonRoadFileReader(str(p)).open()
    except Exception as err:  # noqa: BLE001 — the reader raises whatever its XML and protobuf layers do
        raise ScenarioError(f"{p}: not a CommonRoad scenario ({type(err).__name__}: {err})".replace("\n", " ")) from None


def convert(path: str | Path, planning_problem_id: int | None = None,
            vehicle_type_id: int = DEFAULT_VEHICLE_TYPE) -> Conversion:
    """The CommonRoad file's planning problem (the first, unless named) as an `fcp-scenario/2` scenario."""
    p = Path(path)
    cr, problems = read(p)
    warn: list[str] = []
    ids = sorted(problems.planning_problem_dict)
    if not ids:
        raise ScenarioError(f"{p}: planning_problem: the file has none")
    pp_id = ids[0] if planning_problem_id is None else planning_problem_id
    if pp_id not in problems.planning_problem_dict:
        raise ScenarioError(f"{p}: planning_problem: no id {pp_id} (the file has {ids})")
    if len(ids) > 1:
        warn.append(f"planning_problem: {len(ids)} in the file, only {pp_id} is driven")
    problem = problems.planning_problem_dict[pp_id]
    veh = vehicle_type(vehicle_type_id)

    route = _route(cr, problem, p)
    if route.num_lane_change_actions:
        warn.append(f"route: {route.num_lane_change_actions} lane change(s) on the route (lanelets "
                    f"{list(route.lanelet_ids)}); driven as one reference path through them")
    waypoints = _extended(np.asarray(route.reference_path, dtype=float))
    ref = ReferencePath(waypoints)
    lanelets = _road_lanelets(cr.lanelet_network, list(route.lanelet_ids))
    profile = _profile(ref, lanelets)
    if cr.lanelet_network.traffic_lights:
        warn.append(f"traffic_lights: {len(cr.lanelet_network.traffic_lights)} in the map, not represented "
                    "(the planner does not stop for them)")

    init = problem.initial_state
    xy = np.asarray(init.position, dtype=float)
    s0, d0 = (float(v) for v in ref.to_frenet(xy))
    heading0 = float(ref.frenet_heading(float(init.orientation), s0))
    speed0 = max(0.0, float(getattr(init, "velocity", 0.0) or 0.0))
    obstacles = [o for ob in cr.obstacles if (o := _obstacle(ob, cr.dt, ref, warn)) is not None]
    goal, horizon = _goal(problem, ref, s0, cr.dt, warn)
    cruise = _cruise(goal, speed0, veh)

    right = [r for r in profile[1]]
    left = [v for v in profile[2]]
    data = {
        "format": FORMAT,
        "name": str(cr.scenario_id)[:200],
        "description": f"CommonRoad {cr.scenario_id}, planning problem {pp_id}, converted by fcp",
        "reference_path": {"waypoints": waypoints.tolist()},
        "road": {"right_limit": min(right), "left_limit": max(left), "lane_width": _lane_width(cr, route),
                 "profile": {"s": profile[0], "right": right, "left": left}},
        "ego": {"start": {"s": s0, "d": d0, "heading": heading0, "speed": min(speed0, veh.max_speed)},
                "vehicle": {"length": veh.length, "width": veh.width, "lf": veh.lf, "lr": veh.lr,
                            "max_steer": min(veh.max_steer, 1.2), "max_speed": min(veh.max_speed, 100.0),
                            "max_accel": 2.5, "max_decel": 8.0},
                "cruise_speed": cruise},
        "obstacles": obstacles,
        "perception": {"rate_hz": 1.0 / cr.dt, "range": 100.0},
        "goal": goal,
        "time_limit": horizon,
        "source": {"format": "commonroad", "file": str(p), "benchmark_id": str(cr.scenario_id)[:200],
                   "planning_problem_id": int(pp_id), "dt": float(cr.dt), "vehicle_type": veh.id,
                   "steer_rate_max": veh.steer_rate_max},
    }
    return Conversion(parse_scenario(data, str(p)), warn)


# -- reference path and road ------------------------------------------------------------------
def _route(cr: Any, problem: Any, path: Path) -> Any:
    from commonroad_route_planner.fast_api.fast_api import (
        generate_reference_path_from_scenario_and_planning_problem,
    )

    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            return generate_reference_path_from_scenario_and_planning_problem(cr, problem)
    except Exception as err:  # noqa: BLE001 — the route planner raises bare exceptions for no route
        raise ScenarioError(f"{path}: route: commonroad-route-planner found none ({type(err).__name__}: {err})"
                            .replace("\n", " ")) from None


def _extended(points: np.ndarray) -> np.ndarray:
    """The route resampled every RESAMPLE_STEP m, with straight extensions at both ends."""
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.r_[True, step > 1e-6]
    points = points[keep]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    n = max(2, math.ceil(arc[-1] / RESAMPLE_STEP) + 1)
    stations = np.linspace(0.0, arc[-1], n)
    pts = _rounded(np.c_[np.interp(stations, arc, points[:, 0]), np.interp(stations, arc, points[:, 1])])
    back = pts[0] - pts[1]
    ahead = pts[-1] - pts[-2]
    back /= np.linalg.norm(back)
    ahead /= np.linalg.norm(ahead)
    before = [pts[0] + back * k for k in np.arange(EXTEND_BACK, 0.0, -RESAMPLE_STEP * 5)]
    after = [pts[-1] + ahead * k for k in np.arange(RESAMPLE_STEP * 5, EXTEND_AHEAD + 1e-9, RESAMPLE_STEP * 5)]
    return np.vstack([*before, pts, *after])


def _rounded(pts: np.ndarray, max_iterations: int = 3000) -> np.ndarray:
    """`pts` (evenly spaced [m]) with every bend sharper than 1/MIN_RADIUS rounded off: each point there and
    its neighbours move halfway to their neighbours' midpoint (Laplacian smoothing, the ends fixed) until no
    bend is sharper. Gentle stretches keep their points."""
    pts = pts.copy()
    for _ in range(max_iterations if len(pts) >= 3 else 0):
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        turn = np.abs(wrap_angle(np.diff(np.arctan2(seg[:, 1], seg[:, 0]))))
        sharp = turn > 0.5 * (length[1:] + length[:-1]) / MIN_RADIUS
        if not sharp.any():
            break
        near = np.convolve(sharp, np.ones(5), mode="same") > 0  # the sharp points and two either side
        move = 0.5 * (0.5 * (pts[:-2] + pts[2:]) - pts[1:-1])
        pts[1:-1] += np.where(near[:, None], move, 0.0)
    return pts


def _road_lanelets(network: Any, route_ids: list[int]) -> list[Any]:
    """The route's lanelets and every lanelet beside them, in either direction, lane by lane outwards."""
    seen: dict[int, Any] = {}
    todo = list(route_ids)
    while todo:
        lid = todo.pop()
        if lid in seen or lid is None:
            continue
        lanelet = network.find_lanelet_by_id(lid)
        if lanelet is None:
            continue
        seen[lid] = lanelet
        todo += [n for n in (lanelet.adj_left, lanelet.adj_right) if n is not None and n not in seen]
    return list(seen.values())


def _profile(ref: ReferencePath, lanelets: list[Any]) -> tuple[list[float], list[float], list[float]]:
    """(s, right, left) [m]: along the normal at each station, the stretch of road around the path."""
    from shapely.geometry import LineString
    from shapely.geometry import Polygon as ShapelyPolygon
    from shapely.ops import unary_union

    area = unary_union([ShapelyPolygon(lanelet.polygon.vertices).buffer(0.01) for lanelet in lanelets])
    stations = np.arange(0.0, ref.length, STATION_STEP)
    reach = 60.0
    right_reach, left_reach = _bend_reach(ref, stations, reach)
    rows: list[tuple[float, float, float]] = []
    for s, to_right, to_left in zip(stations, right_reach, left_reach, strict=True):
        a = ref.to_cartesian(s, -to_right)
        b = ref.to_cartesian(s, to_left)
        cut = LineString([tuple(a), tuple(b)]).intersection(area)
        pieces = [g for g in getattr(cut, "geoms", [cut]) if not g.is_empty and g.length > 0]
        for piece in pieces:
            coords = np.asarray(piece.coords, dtype=float)
            d = (np.linalg.norm(coords - a, axis=1) - to_right)
            lo, hi = float(d.min()), float(d.max())
            if lo <= 0.0 <= hi and hi - lo > 0.5:
                rows.append((float(s), max(lo, -99.0), min(hi, 99.0)))
                break
    if not rows:
        raise ScenarioError("road: the reference path runs outside every lanelet of the route")
    s_out, right, left = (list(v) for v in zip(*rows, strict=True))
    return s_out, right, left


def _bend_reach(ref: ReferencePath, stations: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """How far [m] to the right and to the left of each station the road may reach: `reach`, or on the
    inside of a bend within ±BEND_WINDOW `CENTRE_FRACTION`/κ, short of where the normals cross (1 − κd = 0)."""
    fine = np.arange(0.0, ref.length + 0.25, 0.25)
    kappa = ref.curvature(fine)
    half = round(BEND_WINDOW / 0.25)
    padded = np.pad(kappa, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    idx = np.clip(np.searchsorted(fine, stations), 0, len(fine) - 1)
    left_bend = np.maximum(windows.max(axis=1)[idx], 0.0)  # κ > 0: the centre lies to the left
    right_bend = np.maximum(-windows.min(axis=1)[idx], 0.0)
    with np.errstate(divide="ignore"):
        return (np.minimum(reach, CENTRE_FRACTION / right_bend), np.minimum(reach, CENTRE_FRACTION / left_bend))


def _lane_width(cr: Any, route: Any) -> float:
    lanelet = cr.lanelet_network.find_lanelet_by_id(route.lanelet_ids[0])
    width = np.linalg.norm(np.asarray(lanelet.left_vertices) - np.asarray(lanelet.right_vertices), axis=1)
    return float(np.clip(np.median(width), 0.05, 20.0))


# -- obstacles --------------------------------------------------------------------------------
def _box(shape: Shape, oid: int, warn: list[str]) -> tuple[float, float, float, float, float]:
    """(centre x, y, yaw offset, length, width) of a shape in its obstacle's frame [m, rad]."""
    if isinstance(shape, Rectangle):
        return float(shape.center[0]), float(shape.center[1]), float(shape.orientation), float(shape.length), \
            float(shape.width)
    if isinstance(shape, Circle):
        return float(shape.center[0]), float(shape.center[1]), 0.0, 2 * float(shape.radius), 2 * float(shape.radius)
    if isinstance(shape, (Polygon, ShapeGroup)):
        from shapely.geometry import Polygon as ShapelyPolygon
        from shapely.ops import unary_union

        parts = shape.shapes if isinstance(shape, ShapeGroup) else [shape]
        hull = unary_union([ShapelyPolygon(getattr(s, "vertices", None) if isinstance(s, Polygon)
                                           else s.shapely_object.exterior.coords) for s in parts])
        box = np.asarray(hull.minimum_rotated_rectangle.exterior.coords, dtype=float)[:4]
        e1, e2 = box[1] - box[0], box[2] - box[1]
        length, width = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
        yaw = math.atan2(e1[1], e1[0])
        if width > length:
            length, width, yaw = width, length, math.atan2(e2[1], e2[0])
        c = box.mean(axis=0)
        warn.append(f"obstacles.{oid}: a {type(shape).__name__} shape, kept as the {length:.1f} × {width:.1f} m box "
                    "around it")
        return float(c[0]), float(c[1]), yaw, max(length, 0.01), max(width, 0.01)
    raise ScenarioError(f"obstacles.{oid}: shape {type(shape).__name__} is not supported")


def _obstacle(ob: Any, dt: float, ref: ReferencePath, warn: list[str]) -> dict[str, Any] | None:
    oid = int(ob.obstacle_id)
    kind = "pedestrian" if ob.obstacle_type in PEDESTRIAN_TYPES else "vehicle"
    cx, cy, dyaw, length, width = _box(ob.obstacle_shape, oid, warn)
    init = ob.initial_state
    yaw0 = float(init.orientation) + dyaw
    c, si = math.cos(float(init.orientation)), math.sin(float(init.orientation))
    x0 = float(init.position[0]) + c * cx - si * cy
    y0 = float(init.position[1]) + si * cx + c * cy
    out: dict[str, Any] = {"id": str(oid), "kind": kind, "pose": {"x": x0, "y": y0, "yaw": _wrap(yaw0)},
                           "length": min(length, 500.0), "width": min(width, 100.0)}
    if isinstance(ob, StaticObstacle):
        _domain_check(oid, np.array([[x0, y0]]), ref, warn)
        return out
    assert isinstance(ob, DynamicObstacle)
    prediction = ob.prediction
    if not isinstance(prediction, TrajectoryPrediction):
        warn.append(f"obstacles.{oid}: a {type(prediction).__name__}, not a trajectory: kept at its initial state")
        return out
    states = [init, *prediction.trajectory.state_list]
    rows = []
    for st in states:
        yaw = float(st.orientation)
        c, si = math.cos(yaw), math.sin(yaw)
        rows.append({"t": float(st.time_step) * dt,
                     "x": float(st.position[0]) + c * cx - si * cy, "y": float(st.position[1]) + si * cx + c * cy,
                     "yaw": _wrap(yaw + dyaw), "speed": float(getattr(st, "velocity", 0.0) or 0.0)})
    _domain_check(oid, np.array([[r["x"], r["y"]] for r in rows]), ref, warn)
    out["motion"] = {"type": "trajectory", "states": rows}
    return out


def _domain_check(oid: int, xy: np.ndarray, ref: ReferencePath, warn: list[str]) -> None:
    s, d = ref.to_frenet(xy)
    s, d = np.atleast_1d(s), np.atleast_1d(d)
    outside = (s <= 1e-6) | (s >= ref.length - 1e-6) | (np.abs(d) > DOMAIN_MARGIN)
    if outside.any() and not outside.all():
        warn.append(f"obstacles.{oid}: {int(outside.sum())} of its {len(s)} states lie outside the reference "
                    f"path's projection domain (crossing traffic): simulated as given, perceived only within it")


def _wrap(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


# -- goal -------------------------------------------------------------------------------------
def _goal(problem: Any, ref: ReferencePath, s0: float, dt: float, warn: list[str]) -> tuple[dict[str, Any], float]:
    """The goal block and the time limit [s] (the end of the goal's time window)."""
    states = problem.goal.state_list
    if len(states) > 1:
        warn.append(f"goal: {len(states)} alternative goal states, only the first is kept")
    st = states[0]
    goal: dict[str, Any] = {}
    position = getattr(st, "position", None)
    if position is not None:
        xy = _shape_points(position)
        s, _ = ref.to_frenet(xy)
        lo, hi = float(np.min(s)), float(np.max(s))
        if hi <= s0:
            raise ScenarioError(f"goal: its position lies behind the start along the reference path "
                                f"(s {lo:.1f} to {hi:.1f} m, start {s0:.1f} m)")
        goal["s"] = max(lo, s0 + 0.01)
        goal["s_max"] = max(hi, goal["s"] + 0.01)
    else:
        goal["s"] = s0 + 0.01  # anywhere on the road: the time window decides
    time = getattr(st, "time_step", None)
    horizon = 60.0
    if isinstance(time, Interval):
        goal["time"] = {"lo": max(0.0, float(time.start) * dt), "hi": float(time.end) * dt}
        horizon = max(float(time.end) * dt, dt)
    speed = getattr(st, "velocity", None)
    if isinstance(speed, Interval):
        goal["speed"] = {"lo": max(0.0, float(speed.start)), "hi": max(0.0, float(speed.end))}
    orientation = getattr(st, "orientation", None)
    if isinstance(orientation, AngleInterval) and "s_max" in goal:
        mid = 0.5 * (goal["s"] + goal["s_max"])
        yaw = float(ref.heading(mid))
        if not orientation.contains(_wrap(yaw)):
            warn.append(f"goal.orientation: [{orientation.start:.2f}, {orientation.end:.2f}] rad, the path's heading "
                        f"in the goal region is {yaw:.2f} rad (not represented: the goal lies off this path)")
    return goal, min(horizon, 3600.0)


def _shape_points(shape: Shape) -> np.ndarray:
    if isinstance(shape, ShapeGroup):
        return np.vstack([_shape_points(s) for s in shape.shapes])
    if isinstance(shape, Circle):
        return np.asarray(shape.center, dtype=float)[None, :]
    if isinstance(shape, (Rectangle, Polygon)):
        return np.asarray(shape.vertices, dtype=float)
    raise ScenarioError(f"goal.position: shape {type(shape).__name__} is not supported")


def _cruise(goal: dict[str, Any], speed0: float, veh: VehicleType) -> float:
    """The desired speed: the start's (the traffic's), inside the goal's speed interval, at least 1 m/s."""
    v = speed0 if speed0 > 1.0 else 8.0
    if "speed" in goal:
        v = min(max(v, goal["speed"]["lo"]), goal["speed"]["hi"]) if goal["speed"]["hi"] > 0 else v
    return float(min(max(v, 1.0), veh.max_speed, 100.0))


# -- solutions --------------------------------------------------------------------------------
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
    return [KSState(position=np.array([x[k], y[k]]), steering_angle=float(steer[k]), velocity=float(speed[k]),
                    orientation=float(yaw[k]), time_step=int(steps[k])) for k in range(len(steps))]


def write_solution(scenario: Scenario, states: np.ndarray, out: str | Path, computation_time: float | None = None,
                   cost_function: str = "JB1") -> None:
    """A CommonRoad solution file (KS model, the scenario's time step, the vehicle type of the ego); the cost
    function it is scored with is JB1 (jerk), the reactive planner's, unless named."""
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
    )
    from commonroad.common.solution import VehicleType as CrVehicleType
    from commonroad.scenario.trajectory import Trajectory

    src = scenario.source
    assert src is not None  # ks_states raised otherwise
    cr, _ = read(src.file)
    ks = ks_states(scenario, states)
    pps = PlanningProblemSolution(planning_problem_id=src.planning_problem_id, vehicle_model=VehicleModel.KS,
                                  vehicle_type=CrVehicleType(src.vehicle_type), cost_function=CostFunction[cost_function],
                                  trajectory=Trajectory(initial_time_step=ks[0].time_step, state_list=ks))
    solution = Solution(cr.scenario_id, [pps], computation_time=computation_time)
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
            with _warnings.catch_warnings(), _stdout_to_stderr():
                _warnings.simplefilter("ignore")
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

        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            evaluator = CostFunctionEvaluator.init_from_solution(solution)
            pps = solution.planning_problem_solutions[0]
            result = evaluator.evaluate_pp_solution(cr, problems.planning_problem_dict[pps.planning_problem_id],
                                                    pps.trajectory)
        return float(result.total_costs)
    except Exception:  # noqa: BLE001 — the cost needs a route match the evaluator may not find
        return None
