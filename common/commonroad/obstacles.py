"""The scenario's obstacles as `fcp-scenario/2` obstacles, from the planning problem's start on.

Static obstacles keep their pose and box, dynamic ones their given states over time (CommonRoad's rule: in the
scene from the first to the last state); one with occupancy sets instead (a set-based prediction, a phantom
obstacle) follows the box around each occupancy; one without a prediction stands at its initial state; an
environment obstacle (a building) that reaches onto the road is a static box there; pedestrians stay pedestrians;
a shape that is no rectangle is the box around it. A missing orientation is the direction of motion, a missing
velocity the speed between states; a value given as an interval or a shape is taken at its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from commonroad.common.util import Interval
from commonroad.geometry.shape import Shape
from commonroad.prediction.prediction import SetBasedPrediction, TrajectoryPrediction
from commonroad.scenario.obstacle import DynamicObstacle, EnvironmentObstacle, ObstacleType, PhantomObstacle

from common.commonroad.values import Box, box_of, number, position, shapely_of, time_step
from common.frenet import ReferencePath

DOMAIN_MARGIN = 30.0  # [m] |d| beyond which an obstacle state lies outside the path's projection domain
STILL = 1e-3  # [m] a displacement between two states below which no direction of motion is read from it
PEDESTRIAN_TYPES = {ObstacleType.PEDESTRIAN}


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
    step = time_step(values["time_step"], f"{what}.time_step", None)
    x, y = position(values["position"], f"{what}.position", None)
    yaw = number(values["orientation"], f"{what}.orientation", None)
    speed = number(values["velocity"], f"{what}.velocity", None)
    vy = number(values["velocity_y"], f"{what}.velocity_y", None)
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


def scenario_obstacles(cr: Any, k0: int, ref: ReferencePath, road: Any, warn: list[str]) -> list[dict[str, Any]]:
    """Every obstacle of the scenario in the scene from the planning problem's start (time step k0)."""
    out: list[dict[str, Any]] = []
    off_road: list[int] = []
    for ob in cr.obstacles:
        oid = int(ob.obstacle_id)
        what = f"obstacles.{oid}"
        entry: dict[str, Any] | None
        if isinstance(ob, EnvironmentObstacle):
            if not shapely_of(ob.obstacle_shape).intersects(road):
                off_road.append(oid)
                continue
            box = box_of(ob.obstacle_shape, what, None)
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
    box = box_of(ob.obstacle_shape, what, warn)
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


def _occupancy_track(prediction: Any, what: str) -> tuple[Box, list[_State]] | None:
    """(the largest box, its centre's states) of a set-based prediction's occupancies (map frame); None: none."""
    occupancies = list(getattr(prediction, "occupancy_set", None) or [])
    if not occupancies:
        return None
    boxes = [(time_step(o.time_step, f"{what}.occupancy.{i}.time_step", None), box_of(o.shape, what, None))
             for i, o in enumerate(occupancies)]
    states = []
    yaw = boxes[0][1].yaw
    for step, b in boxes:
        # a box's yaw is known up to a half turn: the one nearest the last
        yaw = b.yaw + math.pi * round((yaw - b.yaw) / math.pi)
        states.append(_State(step, b.x, b.y, yaw, None))
    size = Box(0.0, 0.0, 0.0, max(b.length for _, b in boxes), max(b.width for _, b in boxes))
    return size, states


def _entry(oid: int, kind: str, box: Box, given: list[_State], k0: int, dt: float, ref: ReferencePath,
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

