"""CommonRoad scenarios → `fcp-scenario/2`, and driven trajectories → CommonRoad solutions.

Needs the optional extra (`pip install -e ".[commonroad]"`: commonroad-io, commonroad-route-planner,
commonroad-drivability-checker). Nothing imports this module at its own import time: `common/usage.py`
loads it for a `.xml` scenario, `fcp convert` and `fcp bench commonroad` when they run. It is the one module
that reads commonroad-io's objects: every form the format allows (2018b and 2020a files alike, through
commonroad-io's reader) is read here or refused with one line naming the file and the field.

One planning problem becomes one drive along one reference path (`convert`; `convert_all`: every problem of
the file, each its own drive, and `write_solutions` puts them in one solution file, as CommonRoad's checker
wants every problem solved):

- the reference path is commonroad-route-planner's through the lanelet network, its kinks rounded to a
  radius of at least `MIN_RADIUS` (lanelet centre lines of real maps jog where a lane widens or a bay
  starts, down to radii under 1 m), extended straight at both ends (`EXTEND_BACK`, `EXTEND_AHEAD`) so the
  start never sits on its first point;
- the road limits along s are where the normal to the path at each station leaves the union of the
  route's lanelets and their neighbours in either direction (same- and opposite-direction lanes), and on
  the inside of a bend at most `CENTRE_FRACTION` of the way to its centre of curvature: beyond it the
  normals cross, a point has no single (s, d), and a corridor there lets the ego overlap what it sees
  beside it in Frenet coordinates;
- time runs from the planning problem's initial time step (t = 0 there);
- a value given as an interval (a position as a shape, an orientation as an angle interval) is its
  interval's centre in a state (the start, an obstacle's states) and the interval itself in the goal; a
  missing orientation is the direction of motion (the path's at the start), a missing velocity the speed
  between states (0 at the start);
- static obstacles keep their pose and box, dynamic ones their given states over time (CommonRoad's
  rule: in the scene from the first to the last state); one with occupancy sets instead (a set-based
  prediction, a phantom obstacle) follows the box around each occupancy; one without a prediction stands
  at its initial state; an environment obstacle (a building) that reaches onto the road is a static box
  there; pedestrians stay pedestrians; a shape that is no rectangle is the box around it;
- the goal is the s-range its position covers on the path (a shape, shapes or lanelets), its time window
  and speed interval; of alternative goal states the first that lies ahead.

What one reference path cannot hold (a lane change on the route, traffic outside the projection
domain, traffic lights, a goal orientation the path does not meet, a shape that is no box, an interval
taken at its centre) is named, one line each, in `Conversion.warnings`.
"""

from __future__ import annotations

import math
import os
import sys
import warnings as _warnings
from collections.abc import Iterator, Sequence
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
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Circle, Polygon, Rectangle, Shape, ShapeGroup
    from commonroad.prediction.prediction import SetBasedPrediction, TrajectoryPrediction
    from commonroad.scenario.obstacle import (
        DynamicObstacle,
        EnvironmentObstacle,
        ObstacleType,
        PhantomObstacle,
    )

EXTEND_BACK = 30.0  # [m] of straight reference path added before the route's first point
EXTEND_AHEAD = 60.0  # [m] added after its last point
STATION_STEP = 1.0  # [m] between the stations of the road profile
RESAMPLE_STEP = 1.0  # [m] between the waypoints written
MIN_RADIUS = 4.0  # [m] the reference path's least radius: below a tight urban corner's (6-10 m), so only kinks move
CENTRE_FRACTION = 0.8  # [-] of the radius 1/κ inside a bend the road limits reach at most
BEND_WINDOW = 5.0  # [m] along s either side of a station whose sharpest bend sets that station's limit
DOMAIN_MARGIN = 30.0  # [m] |d| beyond which an obstacle state lies outside the path's projection domain
GOAL_SAMPLING = 0.5  # [m] between the points of a goal region's outline projected onto the path
STILL = 1e-3  # [m] a displacement between two states below which no direction of motion is read from it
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


def planning_problem_ids(path: str | Path) -> list[int]:
    """The ids of the file's planning problems, in order (nothing converted); ScenarioError naming the file."""
    _, problems = read(path)
    return sorted(int(i) for i in problems.planning_problem_dict)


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
    k0 = _time_step(init.time_step, "initial_state.time_step", warn)
    xy = _xy(getattr(init, "position", None), "initial_state.position", warn)
    yaw0 = _number(getattr(init, "orientation", None), "initial_state.orientation", warn)
    speed0 = _number(getattr(init, "velocity", None), "initial_state.velocity", warn)
    route = _route(cr, problem, xy, yaw0, speed0, k0)
    if route.num_lane_change_actions:
        warn.append(f"route: {route.num_lane_change_actions} lane change(s) on the route (lanelets "
                    f"{list(route.lanelet_ids)}); driven as one reference path through them")
    waypoints = _extended(np.asarray(route.reference_path, dtype=float))
    ref = ReferencePath(waypoints)
    area = _road_area(_road_lanelets(cr.lanelet_network, list(route.lanelet_ids)))
    profile = _profile(ref, area)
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
    obstacles = _obstacles(cr, k0, ref, area, warn)
    goal, horizon = _goal(problem, ref, s0, k0, cr.dt, warn)
    limit = _speed_limit(cr.lanelet_network, list(route.lanelet_ids))
    cruise = _cruise(goal, speed0, veh, limit)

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
                   "planning_problem_id": pp_id, "dt": float(cr.dt), "vehicle_type": veh.id,
                   "steer_rate_max": veh.steer_rate_max, "initial_time_step": k0},
    }
    return Conversion(parse_scenario(data, label), warn)


# -- values: exact, intervals, shapes ---------------------------------------------------------
def _number(value: Any, what: str, warn: list[str] | None) -> float | None:
    """An exact value, or an interval's centre (named in a warning, where `warn` is given); None when not given."""
    if value is None:
        return None
    if isinstance(value, Interval):
        lo, hi = float(value.start), float(value.end)
        centre = 0.5 * (lo + hi)
        if not math.isfinite(centre):
            raise ScenarioError(f"{what}: the interval [{lo:g}, {hi:g}] has no finite centre")
        if warn is not None:
            warn.append(f"{what}: the interval [{lo:g}, {hi:g}], its centre {centre:g} taken")
        return centre
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(f"{what}: {v} is not a finite number")
    return v


def _time_step(value: Any, what: str, warn: list[str] | None) -> int:
    """A time step: exact, or an interval's centre (rounded down)."""
    v = _number(value, what, warn)
    if v is None:
        raise ScenarioError(f"{what}: not given")
    return math.floor(v + 1e-9)


def _shapely(shape: Shape) -> Any:
    """The shape as a shapely geometry (a shape group as the union of its shapes)."""
    from shapely.ops import unary_union

    if isinstance(shape, ShapeGroup):
        return unary_union([_shapely(s) for s in shape.shapes])
    if isinstance(shape, (Rectangle, Circle, Polygon)):
        return shape.shapely_object
    raise ScenarioError(f"shape {type(shape).__name__} is not supported")


def _xy(position: Any, what: str, warn: list[str] | None) -> np.ndarray:
    """A position [m]: exact, or a shape's centroid (an uncertain position, named in a warning where `warn` is
    given)."""
    if position is None:
        raise ScenarioError(f"{what}: not given")
    if isinstance(position, Shape):
        c = _shapely(position).centroid
        if warn is not None:
                warn.append(f"{what}: a {type(position).__name__}, its centroid ({c.x:.2f}, {c.y:.2f}) taken")
        return np.array([c.x, c.y], dtype=float)
    xy = np.asarray(position, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ScenarioError(f"{what}: {np.asarray(position).tolist()} is no finite (x, y)")
    return xy


# -- reference path and road ------------------------------------------------------------------
def _route(cr: Any, problem: Any, xy: np.ndarray, yaw: float | None, speed: float | None, k0: int) -> Any:
    """The route planner's reference path from the start (its exact values: the route planner takes no interval
    or shape) to the goal."""
    import copy

    from commonroad.scenario.state import InitialState
    from commonroad_route_planner.fast_api.fast_api import (
        generate_reference_path_from_scenario_and_planning_problem,
    )

    problem = copy.deepcopy(problem)
    problem.initial_state = InitialState(position=xy, orientation=yaw or 0.0, velocity=speed or 0.0, time_step=k0,
                                         yaw_rate=0.0, slip_angle=0.0)
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            return generate_reference_path_from_scenario_and_planning_problem(cr, problem)
    except Exception as err:  # noqa: BLE001 — the route planner raises bare exceptions for no route
        raise ScenarioError(f"route: commonroad-route-planner found none ({type(err).__name__}: {err})"
                            .replace("\n", " ")) from None


def _extended(points: np.ndarray) -> np.ndarray:
    """The route resampled every RESAMPLE_STEP m, with straight extensions at both ends."""
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.r_[True, step > 1e-6]
    points = points[keep]
    if len(points) < 2:
        raise ScenarioError("route: the route planner's reference path has no length")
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


def _road_area(lanelets: list[Any]) -> Any:
    """The union of the lanelets' polygons (shapely), each grown by 1 cm so that neighbours join."""
    from shapely.geometry import Polygon as ShapelyPolygon
    from shapely.ops import unary_union

    return unary_union([ShapelyPolygon(lanelet.polygon.vertices).buffer(0.01) for lanelet in lanelets])


def _profile(ref: ReferencePath, area: Any) -> tuple[list[float], list[float], list[float]]:
    """(s, right, left) [m]: along the normal at each station, the stretch of road around the path."""
    from shapely.geometry import LineString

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
@dataclass(frozen=True)
class _Box:
    """A box: centre x, y [m] and yaw [rad] (in its obstacle's frame, or the map's for an occupancy), length and
    width [m]."""

    x: float
    y: float
    yaw: float
    length: float
    width: float


def _box(shape: Shape, what: str, warn: list[str] | None) -> _Box:
    """The shape's box: itself for a rectangle, the square around a circle, the least rotated rectangle around
    anything else (named in a warning when `warn` is given)."""
    if isinstance(shape, Rectangle):
        return _Box(float(shape.center[0]), float(shape.center[1]), float(shape.orientation), float(shape.length),
                    float(shape.width))
    if isinstance(shape, Circle):
        r = 2 * float(shape.radius)
        return _Box(float(shape.center[0]), float(shape.center[1]), 0.0, r, r)
    geometry = _shapely(shape)
    if geometry.is_empty:
        raise ScenarioError(f"{what}: an empty {type(shape).__name__}")
    hull = geometry.minimum_rotated_rectangle
    if hull.geom_type == "Polygon":
        box = np.asarray(hull.exterior.coords, dtype=float)[:4]
    else:  # a shape without area (collinear vertices): the segment or point, as a thin box
        box = np.asarray(hull.coords, dtype=float)
        box = np.vstack([box[0], box[-1], box[-1], box[0]])
    e1, e2 = box[1] - box[0], box[2] - box[1]
    length, width = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
    yaw = math.atan2(e1[1], e1[0]) if length > 0 else 0.0
    if width > length:
        length, width, yaw = width, length, math.atan2(e2[1], e2[0])
    c = box.mean(axis=0)
    if warn is not None:
        warn.append(f"{what}: a {type(shape).__name__} shape, kept as the {length:.1f} × {width:.1f} m box around it")
    return _Box(float(c[0]), float(c[1]), yaw, max(length, 0.01), max(width, 0.01))


@dataclass(frozen=True)
class _State:
    """One state of an obstacle's reference point: time step, x, y [m], orientation [rad] and speed [m/s] (None:
    not given)."""

    step: int
    x: float
    y: float
    yaw: float | None
    speed: float | None


def _state(st: Any, what: str, uncertain: set[str]) -> _State:
    """One state; the names of its values given as intervals or shapes (taken at their centres) go to
    `uncertain`."""
    given = set(st.attributes)  # the fields set (ExtendedPMState derives a velocity_y property it was not given)
    values = {name: getattr(st, name, None) if name in given else None
              for name in ("time_step", "position", "orientation", "velocity", "velocity_y")}
    uncertain.update(name for name, v in values.items() if isinstance(v, (Interval, Shape)))
    step = _time_step(values["time_step"], f"{what}.time_step", None)
    x, y = _xy(values["position"], f"{what}.position", None)
    yaw = _number(values["orientation"], f"{what}.orientation", None)
    speed = _number(values["velocity"], f"{what}.velocity", None)
    vy = _number(values["velocity_y"], f"{what}.velocity_y", None)
    if vy is not None:  # a point-mass state: velocity is its x component
        vx = speed or 0.0
        speed = math.hypot(vx, vy)
        yaw = yaw if yaw is not None else (math.atan2(vy, vx) if speed > 0 else None)
    return _State(step, float(x), float(y), yaw, speed)


def _filled(states: list[_State], dt: float) -> list[_State]:
    """The states in time order, one per time step, with every missing orientation the direction of motion
    (towards the next state, else from the last; held where the obstacle stands) and every missing speed the
    distance between neighbouring states over their time."""
    by_step: dict[int, _State] = {}
    for st in states:
        by_step.setdefault(st.step, st)
    ordered = [by_step[k] for k in sorted(by_step)]
    xy = np.array([(s.x, s.y) for s in ordered], dtype=float)
    t = np.array([s.step for s in ordered], dtype=float) * dt
    out: list[_State] = []
    last_yaw = next((s.yaw for s in ordered if s.yaw is not None), 0.0)
    for i, st in enumerate(ordered):
        j, k = max(i - 1, 0), min(i + 1, len(ordered) - 1)
        step = xy[k] - xy[j]
        yaw = st.yaw
        if yaw is None:
            yaw = math.atan2(step[1], step[0]) if np.hypot(*step) > STILL else last_yaw
        speed = st.speed
        if speed is None:
            speed = float(np.hypot(*step) / (t[k] - t[j])) if k > j else 0.0
        last_yaw = yaw
        out.append(_State(st.step, st.x, st.y, yaw, speed))
    return out


def _obstacles(cr: Any, k0: int, ref: ReferencePath, road: Any, warn: list[str]) -> list[dict[str, Any]]:
    """Every obstacle of the scenario in the scene from the planning problem's start (time step k0)."""
    out: list[dict[str, Any]] = []
    off_road: list[int] = []
    for ob in cr.obstacles:
        oid = int(ob.obstacle_id)
        what = f"obstacles.{oid}"
        entry: dict[str, Any] | None
        if isinstance(ob, EnvironmentObstacle):
            if not _shapely(ob.obstacle_shape).intersects(road):
                off_road.append(oid)
                continue
            box = _box(ob.obstacle_shape, what, None)
            warn.append(f"{what}: an environment obstacle ({ob.obstacle_type.value}) on the road, kept as the "
                        f"{box.length:.1f} × {box.width:.1f} m static box around it")
            entry = _entry(oid, "vehicle", box, [_State(k0, 0.0, 0.0, 0.0, 0.0)], k0, cr.dt, ref, warn, False)
        elif isinstance(ob, PhantomObstacle):
            track = _occupancy_track(ob.prediction, what)
            if track is None:
                warn.append(f"{what}: a phantom obstacle without occupancies, not represented")
                continue
            warn.append(f"{what}: a phantom obstacle, kept as the box around each of its occupancies")
            entry = _entry(oid, "vehicle", track[0], track[1], k0, cr.dt, ref, warn, True)
        else:
            entry = _road_user(ob, what, k0, cr.dt, ref, warn)
        if entry is not None:
            out.append(entry)
    if off_road:
        warn.append(f"obstacles: {len(off_road)} environment obstacle(s) off the road not represented "
                    f"({off_road[:5]}{' …' if len(off_road) > 5 else ''})")
    return out


def _road_user(ob: Any, what: str, k0: int, dt: float, ref: ReferencePath, warn: list[str]) -> dict[str, Any] | None:
    """A static or dynamic obstacle: its initial state and its prediction's states (or occupancies)."""
    oid = int(ob.obstacle_id)
    kind = "pedestrian" if ob.obstacle_type in PEDESTRIAN_TYPES else "vehicle"
    box = _box(ob.obstacle_shape, what, warn)
    uncertain: set[str] = set()
    states = [_state(ob.initial_state, f"{what}.initial_state", uncertain)]
    moving = False
    if isinstance(ob, DynamicObstacle):
        prediction = ob.prediction
        if isinstance(prediction, TrajectoryPrediction):
            states += [_state(st, f"{what}.trajectory.{i}", uncertain)
                       for i, st in enumerate(prediction.trajectory.state_list)]
            moving = True
        elif isinstance(prediction, SetBasedPrediction) and (track := _occupancy_track(prediction, what)):
            warn.append(f"{what}: a set-based prediction, kept as the box around each occupancy")
            first = states[0]  # its own centre and heading, as the occupancies' states give theirs
            yaw = first.yaw or 0.0
            c, si = math.cos(yaw), math.sin(yaw)
            start = _State(first.step, first.x + c * box.x - si * box.y, first.y + si * box.x + c * box.y,
                           yaw + box.yaw, first.speed)
            return _entry(oid, kind, track[0], [start, *track[1]], k0, dt, ref, warn, True)
        else:
            warn.append(f"{what}: no trajectory ({type(prediction).__name__}): kept at its initial state")
    if uncertain:
        warn.append(f"{what}: {', '.join(sorted(uncertain))} given as intervals or shapes, their centres taken")
    return _entry(oid, kind, box, states, k0, dt, ref, warn, moving)


def _occupancy_track(prediction: Any, what: str) -> tuple[_Box, list[_State]] | None:
    """(the largest box, its centre's states) of a set-based prediction's occupancies (map frame); None: none."""
    occupancies = list(getattr(prediction, "occupancy_set", None) or [])
    if not occupancies:
        return None
    boxes = [(_time_step(o.time_step, f"{what}.occupancy.{i}.time_step", None), _box(o.shape, what, None))
             for i, o in enumerate(occupancies)]
    states = []
    yaw = boxes[0][1].yaw
    for step, b in boxes:
        # a box's yaw is known up to a half turn: the one nearest the last
        yaw = b.yaw + math.pi * round((yaw - b.yaw) / math.pi)
        states.append(_State(step, b.x, b.y, yaw, None))
    size = _Box(0.0, 0.0, 0.0, max(b.length for _, b in boxes), max(b.width for _, b in boxes))
    return size, states


def _entry(oid: int, kind: str, box: _Box, given: list[_State], k0: int, dt: float, ref: ReferencePath,
           warn: list[str], moving: bool) -> dict[str, Any] | None:
    """The scenario's obstacle: `box` in the frame of the states' reference point, the states from time step k0
    on (t = 0 there); static (`moving` false) at the first state. None: gone before k0."""
    states = _filled(given, dt)

    def centre(st: _State) -> dict[str, float]:
        yaw = float(st.yaw or 0.0)
        c, si = math.cos(yaw), math.sin(yaw)
        return {"t": (st.step - k0) * dt, "x": st.x + c * box.x - si * box.y, "y": st.y + si * box.x + c * box.y,
                "yaw": _wrap(yaw + box.yaw), "speed": float(st.speed or 0.0)}

    rows = [centre(st) for st in states]
    out: dict[str, Any] = {"id": str(oid), "kind": kind, "length": min(box.length, 500.0),
                           "width": min(box.width, 100.0)}
    if not moving or len(rows) == 1:
        out["pose"] = {k: rows[0][k] for k in ("x", "y", "yaw")}
        _domain_check(oid, np.array([[rows[0]["x"], rows[0]["y"]]]), ref, warn)
        return out
    rows = _from_start(rows)
    if not rows:
        warn.append(f"obstacles.{oid}: its states end before the planning problem's start (time step {k0})")
        return None
    out["pose"] = {k: rows[0][k] for k in ("x", "y", "yaw")}
    _domain_check(oid, np.array([[r["x"], r["y"]] for r in rows]), ref, warn)
    out["motion"] = {"type": "trajectory", "states": rows}
    return out


def _from_start(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """The rows from t = 0 on, with the state at t = 0 interpolated where the obstacle was there already."""
    later = [r for r in rows if r["t"] >= -1e-9]
    earlier = [r for r in rows if r["t"] < -1e-9]
    if earlier and later and later[0]["t"] > 1e-9:
        a, b = earlier[-1], later[0]
        w = -a["t"] / (b["t"] - a["t"])
        dyaw = _wrap(b["yaw"] - a["yaw"])
        later.insert(0, {"t": 0.0, "x": a["x"] + w * (b["x"] - a["x"]), "y": a["y"] + w * (b["y"] - a["y"]),
                         "yaw": _wrap(a["yaw"] + w * dyaw), "speed": a["speed"] + w * (b["speed"] - a["speed"])})
    for r in later:
        r["t"] = max(r["t"], 0.0)
    return later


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
def _goal(problem: Any, ref: ReferencePath, s0: float, k0: int, dt: float,
          warn: list[str]) -> tuple[dict[str, Any], float]:
    """The goal block and the time limit [s] (the end of the goal's time window): the first goal state that lies
    ahead of the start along the path with its window not over at the start."""
    states = list(problem.goal.state_list)
    if not states:
        raise ScenarioError("goal: no goal state")
    refusals = []
    for i, st in enumerate(states):
        what = "goal" if len(states) == 1 else f"goal.{i}"
        try:
            goal, horizon = _goal_state(st, what, ref, s0, k0, dt, warn)
        except ScenarioError as err:
            refusals.append(str(err))
            continue
        if len(states) > 1:
            warn.append(f"goal: {len(states)} alternative goal states, state {i} kept (the first ahead on the path)")
        return goal, horizon
    raise ScenarioError(refusals[0] if len(refusals) == 1 else f"goal: none of the {len(states)} goal states can "
                        f"be driven to ({refusals[0]})")


def _goal_state(st: Any, what: str, ref: ReferencePath, s0: float, k0: int, dt: float,
                warn: list[str]) -> tuple[dict[str, Any], float]:
    goal: dict[str, Any] = {}
    position = getattr(st, "position", None)
    if position is not None:
        if not isinstance(position, Shape):
            raise ScenarioError(f"{what}.position: {type(position).__name__} is no shape")
        xy = _outline_points(position, f"{what}.position")
        s, _ = ref.to_frenet(xy)
        lo, hi = float(np.min(s)), float(np.max(s))
        if hi <= s0:
            raise ScenarioError(f"{what}: its position lies behind the start along the reference path "
                                f"(s {lo:.1f} to {hi:.1f} m, start {s0:.1f} m)")
        goal["s"] = max(lo, s0 + 0.01)
        goal["s_max"] = max(hi, goal["s"] + 0.01)
    else:
        goal["s"] = s0 + 0.01  # anywhere on the road: the time window decides
    time = getattr(st, "time_step", None)
    horizon = 60.0
    if time is not None:
        lo_step, hi_step = (time.start, time.end) if isinstance(time, Interval) else (time, time)
        lo_t, hi_t = (float(lo_step) - k0) * dt, (float(hi_step) - k0) * dt
        if not hi_t >= 0.0:
            raise ScenarioError(f"{what}.time_step: the window (steps {lo_step} to {hi_step}) ends before the start "
                                f"(step {k0})")
        hi_t = min(hi_t, 3600.0)
        goal["time"] = {"lo": min(max(0.0, lo_t), hi_t), "hi": hi_t}
        horizon = max(hi_t, dt)
    speed = getattr(st, "velocity", None)
    if speed is not None:
        lo_v, hi_v = (speed.start, speed.end) if isinstance(speed, Interval) else (speed, speed)
        if not float(hi_v) >= 0.0:
            raise ScenarioError(f"{what}.velocity: [{float(lo_v):g}, {float(hi_v):g}] m/s asks for reversing")
        goal["speed"] = {"lo": min(max(0.0, float(lo_v)), 100.0), "hi": min(float(hi_v), 100.0)}
    orientation = getattr(st, "orientation", None)
    if orientation is not None and "s_max" in goal:
        o_lo, o_hi = ((orientation.start, orientation.end) if isinstance(orientation, Interval)
                      else (orientation, orientation))
        mid = 0.5 * (goal["s"] + goal["s_max"])
        yaw = float(ref.heading(mid))
        if not _angle_within(yaw, float(o_lo), float(o_hi)):
            warn.append(f"{what}.orientation: [{float(o_lo):.2f}, {float(o_hi):.2f}] rad, the path's heading in the "
                        f"goal region is {yaw:.2f} rad (not represented: the goal lies off this path)")
    return goal, min(horizon, 3600.0)


def _angle_within(a: float, lo: float, hi: float, tolerance: float = 1e-6) -> bool:
    """a [rad] in [lo, hi] modulo a turn."""
    return (a - lo) % (2 * math.pi) <= (hi - lo) + tolerance


def _outline_points(shape: Shape, what: str) -> np.ndarray:
    """Points every GOAL_SAMPLING m along the outline of a goal region (every part of a shape group) [m]."""
    try:
        geometry = _shapely(shape)
    except ScenarioError as err:
        raise ScenarioError(f"{what}: {err}") from None
    parts = getattr(geometry, "geoms", [geometry])
    points = [np.asarray(part.exterior.segmentize(GOAL_SAMPLING).coords, dtype=float) for part in parts
              if part.geom_type == "Polygon" and not part.is_empty]
    if not points:
        raise ScenarioError(f"{what}: a {type(shape).__name__} without area")
    return np.vstack(points)


def _speed_limit(net: Any, lanelet_ids: Sequence[int]) -> float | None:
    """The lowest speed limit [m/s] the map's signs set on the route's lanelets (a max-speed sign, of whatever
    country; a 2018b lanelet's speedLimit reads as one); None when none of them has one."""
    signs = {sign.traffic_sign_id: sign for sign in net.traffic_signs}
    limits = []
    for lid in lanelet_ids:
        lanelet = net.find_lanelet_by_id(lid)
        for sign_id in getattr(lanelet, "traffic_signs", None) or ():
            sign = signs.get(sign_id)
            for element in sign.traffic_sign_elements if sign is not None else ():
                if getattr(element.traffic_sign_element_id, "name", "") != "MAX_SPEED":
                    continue
                for value in element.additional_values:
                    try:
                        v = float(value)
                    except (TypeError, ValueError):
                        continue
                    if math.isfinite(v) and v > 0.0:
                        limits.append(v)
    return min(limits) if limits else None


def _cruise(goal: dict[str, Any], speed0: float, veh: VehicleType, limit: float | None = None) -> float:
    """The desired speed: the road's speed limit on the route (`_speed_limit`) where the map sets one — the
    speed a driver keeps to on a free road, whatever the speed the file starts the ego at — else the start's
    (the traffic's); inside the goal's speed interval, at least 1 m/s."""
    v = limit if limit is not None else speed0 if speed0 > 1.0 else 8.0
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
            return float(sum(evaluator.evaluate_pp_solution(cr, problems.planning_problem_dict[pps.planning_problem_id],
                                                            pps.trajectory).total_costs
                             for pps in solution.planning_problem_solutions))
    except Exception:  # noqa: BLE001 — the cost needs a route match the evaluator may not find
        return None
