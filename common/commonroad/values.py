"""CommonRoad values as one state reads them: an exact number, an interval (taken at its centre), a position
given as a shape (taken at its centroid), a shape as the box around it. ScenarioError names the field."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from commonroad.common.util import Interval
from commonroad.geometry.shape import Circle, Polygon, Rectangle, Shape, ShapeGroup

from common.scenario import ScenarioError


def number(value: Any, what: str, warn: list[str] | None) -> float | None:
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


def time_step(value: Any, what: str, warn: list[str] | None) -> int:
    """A time step: exact, or an interval's centre (rounded down)."""
    v = number(value, what, warn)
    if v is None:
        raise ScenarioError(f"{what}: not given")
    return math.floor(v + 1e-9)


def shapely_of(shape: Shape) -> Any:
    """The shape as a shapely geometry (a shape group as the union of its shapes)."""
    from shapely.ops import unary_union

    if isinstance(shape, ShapeGroup):
        return unary_union([shapely_of(s) for s in shape.shapes])
    if isinstance(shape, (Rectangle, Circle, Polygon)):
        return shape.shapely_object
    raise ScenarioError(f"shape {type(shape).__name__} is not supported")


def position(value: Any, what: str, warn: list[str] | None) -> np.ndarray:
    """A position [m]: exact, or a shape's centroid (an uncertain position, named in a warning where `warn` is
    given)."""
    if value is None:
        raise ScenarioError(f"{what}: not given")
    if isinstance(value, Shape):
        c = shapely_of(value).centroid
        if warn is not None:
            warn.append(f"{what}: a {type(value).__name__}, its centroid ({c.x:.2f}, {c.y:.2f}) taken")
        return np.array([c.x, c.y], dtype=float)
    xy = np.asarray(value, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ScenarioError(f"{what}: {np.asarray(value).tolist()} is no finite (x, y)")
    return xy


@dataclass(frozen=True)
class Box:
    """A box: centre x, y [m] and yaw [rad] (in its obstacle's frame, or the map's for an occupancy), length and
    width [m]."""

    x: float
    y: float
    yaw: float
    length: float
    width: float


def box_of(shape: Shape, what: str, warn: list[str] | None) -> Box:
    """The shape's box: itself for a rectangle, the square around a circle, the least rotated rectangle around
    anything else (named in a warning when `warn` is given)."""
    if isinstance(shape, Rectangle):
        return Box(float(shape.center[0]), float(shape.center[1]), float(shape.orientation), float(shape.length),
                    float(shape.width))
    if isinstance(shape, Circle):
        r = 2 * float(shape.radius)
        return Box(float(shape.center[0]), float(shape.center[1]), 0.0, r, r)
    geometry = shapely_of(shape)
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
    return Box(float(c[0]), float(c[1]), yaw, max(length, 0.01), max(width, 0.01))

