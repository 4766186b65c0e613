"""The tracker tests' paths, obstacles and one speed plan (shared by the tests of services/tracker/)."""

import math

import numpy as np

from common.model import EgoState, FrenetObstacle, ObstacleKind, Path, PathStatus
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.core import SpeedProfile, plan_speed

VEHICLE = Vehicle()
CFG = TrackerConfig()
HALF_SUM_PED = 0.5 * VEHICLE.length + 0.25  # ego + pedestrian half-lengths [m]


def straight(n: int = 101, ds: float = 1.0, d: float = 0.0) -> Path:
    s = ds * np.arange(n)
    z = np.zeros(n)
    return Path(s=s, d=z + d, phi=z, u=z[:-1], x=s.copy(), y=z + d, yaw=z.copy(), kappa=z.copy())


def circle(radius: float = 20.0, n: int = 121, ds: float = 1.0) -> Path:
    s = ds * np.arange(n)
    a = s / radius
    z = np.zeros(n)
    return Path(
        s=s, d=z, phi=z, u=z[:-1], x=radius * np.sin(a), y=radius - radius * np.cos(a), yaw=a,
        kappa=np.full(n, 1.0 / radius),
    )


def with_kappa(path: Path, kappa) -> Path:
    """Same geometry, other curvature values (the profile only reads κ and the knot spacing)."""
    return Path(s=path.s, d=path.d, phi=path.phi, u=path.u, x=path.x, y=path.y, yaw=path.yaw, kappa=np.asarray(kappa))


def mover(oid, s, d, vs, vd, length=0.5, width=0.5, kind=ObstacleKind.PEDESTRIAN, horizon=8.0) -> FrenetObstacle:
    t = np.arange(0.0, horizon + 1e-9, 0.1)
    box = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]]) * (0.5 * length, 0.5 * width) + (s, d)
    return FrenetObstacle(
        id=oid, kind=kind, members=(oid,), s=s, d=d, heading=math.atan2(vd, vs), speed=math.hypot(vs, vd),
        vs=vs, vd=vd, outline=box, points=box, footprint=box, dynamic=True,
        prediction=np.c_[t, s + vs * t, d + vd * t],
    )


def ego_at(speed: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> EgoState:
    return EgoState(x=x, y=y, yaw=yaw, speed=speed)


def plan(path=None, speed=5.0, ego_s=0.0, cruise=5.0, stop_s=None, dynamic=(), status=PathStatus.OPTIMAL):
    path = path or straight()
    return plan_speed(path, status, ego_at(speed, x=ego_s), ego_s, cruise, VEHICLE, stop_s, dynamic, CFG)


def knot_accels(profile: SpeedProfile, path: Path, k0: int = 0) -> np.ndarray:
    dl = np.hypot(np.diff(path.x), np.diff(path.y))
    return ((profile.v[1:] ** 2 - profile.v[:-1] ** 2) / (2 * dl))[k0:]


def parked(oid: str, s: float, d: float, length: float = 5.0, width: float = 2.0,
           heading: float = 0.0) -> FrenetObstacle:
    from common.geometry import box_corners

    box = box_corners(s, d, heading, length, width)
    return FrenetObstacle(
        id=oid, kind=ObstacleKind.VEHICLE, members=(oid,), s=s, d=d, heading=heading, speed=0.0, vs=0.0, vd=0.0,
        outline=box_corners(s, d, heading, length + 6.0, width + 1.0), points=box, footprint=box, dynamic=False,
    )


def swerve(n: int = 101, centre: float = 40.0, offset: float = 2.6) -> Path:
    """Straight lane with a smooth swerve to d = offset around s = centre (x = s, y = d: a straight reference)."""
    s = np.arange(float(n))
    d = offset * np.exp(-(((s - centre) / 8.0) ** 2))
    z = np.zeros(n)
    phi = np.arctan(np.gradient(d, s))
    return Path(s=s, d=d, phi=phi, u=z[:-1], x=s.copy(), y=d.copy(), yaw=phi.copy(), kappa=z.copy())


def ego_box_overlaps(path: Path, s: float, ob: FrenetObstacle) -> bool:
    from common.geometry import box_corners, convex_overlap

    d, phi = np.interp(s, path.s, path.d), np.interp(s, path.s, path.phi)
    return convex_overlap(box_corners(s, d, phi, VEHICLE.length, VEHICLE.width), ob.footprint)
