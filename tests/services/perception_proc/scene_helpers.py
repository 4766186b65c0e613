"""The Data Processor tests' objects and checks: objects placed in the Frenet frame of a straight or the curved road,
one DP cycle on them, and checks of outlines and edge points (shared by the tests of services/perception_proc/)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from common.frenet import ReferencePath
from common.model import EgoState, FrenetObstacle, FrenetScene, ObjectKind, PerceivedObject, RoadLimits
from common.scenario import load_scenario
from services.perception_proc.config import PerceptionConfig
from services.perception_proc.core import process

SCENARIOS = Path(__file__).parents[3] / "scenarios"
STRAIGHT = ReferencePath([[0.0, 0.0], [300.0, 0.0]])  # s = x, d = y
CURVED_SCENARIO = load_scenario(SCENARIOS / "curved_road.json")
CURVED = ReferencePath(CURVED_SCENARIO.reference_path.waypoints)
ROAD = RoadLimits(right=-2.5, left=5.25)
EGO = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0)
DEFAULTS = PerceptionConfig()
# Box-geometry tests use a 3 m longitudinal buffer so lengths and widths are told apart.
CFG = PerceptionConfig(longitudinal_buffer=3.0, prediction_horizon=6.0)


def obj(
    oid: str,
    s: float,
    d: float,
    *,
    heading: float = 0.0,
    speed: float = 0.0,
    kind: ObjectKind = ObjectKind.VEHICLE,
    length: float | None = None,
    width: float | None = None,
    ref: ReferencePath = STRAIGHT,
) -> PerceivedObject:
    """An object placed in Frenet (heading relative to the tangent), given to the DP in the map frame."""
    x, y = ref.to_cartesian(s, d)
    vehicle = kind == ObjectKind.VEHICLE
    return PerceivedObject(
        id=oid,
        kind=kind,
        x=float(x),
        y=float(y),
        yaw=float(ref.map_yaw(heading, s)),
        speed=speed,
        length=(4.5 if vehicle else 0.5) if length is None else length,
        width=(1.8 if vehicle else 0.5) if width is None else width,
    )


def ped(oid: str, s: float, d: float, **kw) -> PerceivedObject:
    return obj(oid, s, d, kind=ObjectKind.PEDESTRIAN, **kw)


def run(objects, ref: ReferencePath = STRAIGHT, config: PerceptionConfig = CFG, ego: EgoState = EGO) -> FrenetScene:
    return process(objects, ego, ref, ROAD, config)


def by_id(scene: FrenetScene) -> dict[str, FrenetObstacle]:
    return {o.id: o for o in scene.obstacles}


def box_corners(o: PerceivedObject, long_buf: float = 0.0, lat_buf: float = 0.0) -> np.ndarray:
    """Map-frame corners of an object's box, grown by the buffers [m]."""
    a, b = 0.5 * o.length + long_buf, 0.5 * o.width + lat_buf
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    body = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
    return np.c_[o.x + c * body[:, 0] - s * body[:, 1], o.y + s * body[:, 0] + c * body[:, 1]]


def inside_convex(polygon: np.ndarray, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Whether points q (m, 2) lie in the counter-clockwise convex polygon (n ≥ 3, 2)."""
    edge = np.roll(polygon, -1, axis=0) - polygon
    rel = q[:, None, :] - polygon[None, :, :]
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    return np.all(cross >= -tol, axis=1)


def assert_edge_points(o: FrenetObstacle, spacing: float) -> None:
    """Points run along the closed outline, at most `spacing` apart, starting at each vertex."""
    closed = np.vstack([o.points, o.points[:1]])
    assert np.max(np.linalg.norm(np.diff(closed, axis=0), axis=1)) <= spacing + 1e-9
    for corner in o.outline:
        assert np.min(np.linalg.norm(o.points - corner, axis=1)) <= 1e-9
