"""The reference path and the road of one planning problem.

- The reference path is commonroad-route-planner's through the lanelet network, its kinks rounded to a radius of
  at least `MIN_RADIUS` (lanelet centre lines of real maps jog where a lane widens or a bay starts, down to radii
  under 1 m), extended straight at both ends (`EXTEND_BACK`, `EXTEND_AHEAD`) so the start never sits on its first
  point.
- The road limits along s are where the normal to the path at each station leaves the union of the route's
  lanelets and their neighbours in either direction (same- and opposite-direction lanes), and on the inside of a
  bend at most `CENTRE_FRACTION` of the way to its centre of curvature: beyond it the normals cross, a point has
  no single (s, d), and a corridor there lets the ego overlap what it sees beside it in Frenet coordinates.
- The speed limit is the lowest the map's signs set on the route.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from common.frenet import ReferencePath, wrap_angle
from common.scenario import ScenarioError

EXTEND_BACK = 30.0  # [m] of straight reference path added before the route's first point
EXTEND_AHEAD = 60.0  # [m] added after its last point
STATION_STEP = 1.0  # [m] between the stations of the road profile
RESAMPLE_STEP = 1.0  # [m] between the waypoints written
MIN_RADIUS = 4.0  # [m] the reference path's least radius: below a tight urban corner's (6-10 m), so only kinks move
CENTRE_FRACTION = 0.8  # [-] of the radius 1/κ inside a bend the road limits reach at most
BEND_WINDOW = 5.0  # [m] along s either side of a station whose sharpest bend sets that station's limit


def reference_route(cr: Any, problem: Any, xy: np.ndarray, yaw: float | None, speed: float | None, k0: int) -> Any:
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
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return generate_reference_path_from_scenario_and_planning_problem(cr, problem)
    except Exception as err:  # noqa: BLE001 — the route planner raises bare exceptions for no route
        raise ScenarioError(f"route: commonroad-route-planner found none ({type(err).__name__}: {err})"
                            .replace("\n", " ")) from None


def extended(points: np.ndarray) -> np.ndarray:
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


def road_lanelets(network: Any, route_ids: list[int]) -> list[Any]:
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


def road_area(lanelets: list[Any]) -> Any:
    """The union of the lanelets' polygons (shapely), each grown by 1 cm so that neighbours join."""
    from shapely.geometry import Polygon as ShapelyPolygon
    from shapely.ops import unary_union

    return unary_union([ShapelyPolygon(lanelet.polygon.vertices).buffer(0.01) for lanelet in lanelets])


def road_profile(ref: ReferencePath, area: Any) -> tuple[list[float], list[float], list[float]]:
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


def lane_width(cr: Any, route: Any) -> float:
    lanelet = cr.lanelet_network.find_lanelet_by_id(route.lanelet_ids[0])
    width = np.linalg.norm(np.asarray(lanelet.left_vertices) - np.asarray(lanelet.right_vertices), axis=1)
    return float(np.clip(np.median(width), 0.05, 20.0))


def speed_limit(net: Any, lanelet_ids: Sequence[int]) -> float | None:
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

