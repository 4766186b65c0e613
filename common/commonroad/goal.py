"""The planning problem's goal as an `fcp-scenario/2` goal: the s-range its position covers on the reference path
(a shape, shapes or lanelets), its time window and speed interval; of alternative goal states the first that lies
ahead. A goal orientation the path does not meet, and a region wholly beside the road (a parking or loading bay
off the lanelet network: the goal keeps only its s-range), are named in a warning."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from commonroad.common.util import Interval
from commonroad.geometry.shape import Shape

from common.commonroad.values import shapely_of
from common.frenet import ReferencePath
from common.scenario import ScenarioError

GOAL_SAMPLING = 0.5  # [m] between the points of a goal region's outline projected onto the path
BESIDE_THE_ROAD = "m beside the path, off the road there"  # in the warning of a region off the road (`off_road_goal`)
RoadProfile = tuple[list[float], list[float], list[float]]  # (s, right, left) [m], as `road.road_profile` gives it


def goal_region(problem: Any, ref: ReferencePath, s0: float, k0: int, dt: float,
          warn: list[str], road: RoadProfile | None = None) -> tuple[dict[str, Any], float]:
    """The goal block and the time limit [s] (the end of the goal's time window): the first goal state that lies
    ahead of the start along the path with its window not over at the start. `road`: the road's limits along the
    path, to name a region that lies wholly beside it."""
    states = list(problem.goal.state_list)
    if not states:
        raise ScenarioError("goal: no goal state")
    refusals = []
    for i, st in enumerate(states):
        what = "goal" if len(states) == 1 else f"goal.{i}"
        try:
            goal, horizon = _goal_state(st, what, ref, s0, k0, dt, warn, road)
        except ScenarioError as err:
            refusals.append(str(err))
            continue
        if len(states) > 1:
            warn.append(f"goal: {len(states)} alternative goal states, state {i} kept (the first ahead on the path)")
        return goal, horizon
    raise ScenarioError(refusals[0] if len(refusals) == 1 else f"goal: none of the {len(states)} goal states can "
                        f"be driven to ({refusals[0]})")


def _goal_state(st: Any, what: str, ref: ReferencePath, s0: float, k0: int, dt: float,
                warn: list[str], road: RoadProfile | None = None) -> tuple[dict[str, Any], float]:
    goal: dict[str, Any] = {}
    position = getattr(st, "position", None)
    if position is not None:
        if not isinstance(position, Shape):
            raise ScenarioError(f"{what}.position: {type(position).__name__} is no shape")
        xy = _outline_points(position, f"{what}.position")
        s, d = ref.to_frenet(xy)
        lo, hi = float(np.min(s)), float(np.max(s))
        if hi <= s0:
            raise ScenarioError(f"{what}: its position lies behind the start along the reference path "
                                f"(s {lo:.1f} to {hi:.1f} m, start {s0:.1f} m)")
        if road is not None:
            _beside_the_road(what, lo, hi, float(np.min(d)), float(np.max(d)), road, warn)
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


def _beside_the_road(what: str, s_lo: float, s_hi: float, d_lo: float, d_hi: float, road: RoadProfile,
                     warn: list[str]) -> None:
    """A warning when the region (s_lo..s_hi, d_lo..d_hi [m]) lies wholly outside the road's limits over its
    s-range: the ego drives the road and cannot be inside it, whatever its s."""
    stations, right, left = (np.asarray(v, dtype=float) for v in road)
    near = (stations >= s_lo - 1.0) & (stations <= s_hi + 1.0)  # a station either side (road.STATION_STEP 1 m)
    if not near.any():
        near = np.abs(stations - 0.5 * (s_lo + s_hi)) == np.min(np.abs(stations - 0.5 * (s_lo + s_hi)))
    r, lft = float(np.min(right[near])), float(np.max(left[near]))
    if d_hi < r or d_lo > lft:
        warn.append(f"{what}.position: the region lies {d_lo:.1f} to {d_hi:.1f} {BESIDE_THE_ROAD} ({r:.1f} to "
                    f"{lft:.1f} m; a bay off the lanelet network): not represented, only its s-range {s_lo:.1f} to "
                    f"{s_hi:.1f} m is kept, so the drive cannot reach it")


def off_road_goal(warnings: list[str]) -> str | None:
    """Of a conversion's warnings, where its goal region lies beside the road (`_beside_the_road`), else None."""
    for line in warnings:
        if BESIDE_THE_ROAD in line:
            return line.split(": ", 1)[1].split(": not represented", 1)[0]
    return None


def _angle_within(a: float, lo: float, hi: float, tolerance: float = 1e-6) -> bool:
    """a [rad] in [lo, hi] modulo a turn."""
    return (a - lo) % (2 * math.pi) <= (hi - lo) + tolerance


def _outline_points(shape: Shape, what: str) -> np.ndarray:
    """Points every GOAL_SAMPLING m along the outline of a goal region (every part of a shape group) [m]."""
    try:
        geometry = shapely_of(shape)
    except ScenarioError as err:
        raise ScenarioError(f"{what}: {err}") from None
    parts = getattr(geometry, "geoms", [geometry])
    points = [np.asarray(part.exterior.segmentize(GOAL_SAMPLING).coords, dtype=float) for part in parts
              if part.geom_type == "Polygon" and not part.is_empty]
    if not points:
        raise ScenarioError(f"{what}: a {type(shape).__name__} without area")
    return np.vstack(points)

