"""Keep-out: a yield to a car that keeps to one side of the path, by a stop the ego cannot make before the path enters
that car's band, made in the ego's lane instead, on the path held out of the band (see `speed.plan_speed`). Pure."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from common.model import EgoState, FrenetObstacle, ObstacleKind, Path
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.conflicts import _Conflicts, _Mover
from services.tracker.control import project
from services.tracker.profile import SpeedDecision, SpeedProfile, _Track
from services.tracker.stops import first_static_hit


def keep_out(path: Path, profile: SpeedProfile, ego: EgoState, ego_s: float, vehicle: Vehicle,
              dynamic: Sequence[FrenetObstacle], static: Sequence[FrenetObstacle], config: TrackerConfig,
              yielding_to: frozenset[str], passing: frozenset[str],
              keeping_out: str | None) -> tuple[Path, str] | None:
    """The path held out of a car's band, and that car's id: the car a YIELD profile yields to, when the
    profile is the earliest stop taken for want of one that clears the car (`SpeedProfile.clear`) and it comes
    to rest only past where the path enters that band, or `keeping_out` while it has still to come alongside;
    only while a stop at max_decel short of the static obstacles on the held path is still possible. Else
    None (see `plan_speed`)."""
    # a yield that clears the car by the conflict checks may rest inside its band (the car is far off,
    # `band_start`); one without a stop lets it by while slowing: the path as planned, either way
    earliest = profile.decision is SpeedDecision.YIELD and not profile.clear and profile.stop_s is not None
    yielded = profile.obstacle_id if earliest else None
    if keeping_out is None and yielded is None:
        return None  # most cycles: nothing to hold, nothing built
    cars = {o.id: _Mover.of(o, config) for o in dynamic  # a pedestrian keeps to no lane
            if o.kind is ObstacleKind.VEHICLE and o.id in (keeping_out, yielded)}
    track = _Track.of(path, ego_s)
    checks = _Conflicts(path=path, track=track, movers=(), tau=np.zeros(1), ego_half_length=0.5 * vehicle.length,
                        ego_half_width=0.5 * vehicle.width, config=config, passing=passing, yielding=yielding_to,
                        ego_offset=project(path, ego.x, ego.y).offset)
    if keeping_out in cars and checks.comes_alongside(cars[keeping_out]):
        car = keeping_out
    elif yielded in cars:
        car = yielded
    else:
        return None
    bounds = checks.side_bounds(cars[car])
    if bounds is None:
        return None
    d = np.asarray(path.d, dtype=float)[track.k0 :]
    outside = np.flatnonzero((d < bounds[0]) | (d > bounds[1]))
    if outside.size == 0:
        return None  # the path stays out of the band
    if car != keeping_out and profile.stop_s is not None and profile.stop_s < float(track.s[track.k0 + outside[0]]):
        return None  # the earliest stop rests before the band
    held = held_out(path, *bounds)
    hit = first_static_hit(held, _Track.of(held, ego_s), static, vehicle.length, vehicle.width, config.static_margin)
    if hit is not None and max(float(ego.speed), 0.0) ** 2 / (2.0 * vehicle.max_decel) > hit.s - ego_s:
        return None  # too late to stop short of what the swerve goes round: the swerve it is
    return held, car


def held_out(path: Path, d_lo: float, d_hi: float) -> Path:
    """`path` with d clipped to [d_lo, d_hi] [m]: the clipped knots move along the reference's normal
    (θ_ref = yaw − φ) and run parallel to the reference there (φ = 0); κ from the new heading along the arc
    at and next to them."""
    d = np.asarray(path.d, dtype=float)
    held = np.clip(d, d_lo, d_hi)
    moved = held != d
    theta_ref = np.asarray(path.yaw, dtype=float) - np.asarray(path.phi, dtype=float)
    x = np.asarray(path.x, dtype=float) - (held - d) * np.sin(theta_ref)
    y = np.asarray(path.y, dtype=float) + (held - d) * np.cos(theta_ref)
    yaw = np.where(moved, theta_ref, path.yaw)
    arc = np.r_[0.0, np.cumsum(np.maximum(np.hypot(np.diff(x), np.diff(y)), 1e-9))]
    near = moved | np.r_[moved[1:], False] | np.r_[False, moved[:-1]]
    kappa = np.where(near, np.gradient(np.unwrap(yaw), arc), path.kappa)
    return replace(path, d=held, phi=np.where(moved, 0.0, path.phi), x=x, y=y, yaw=yaw, kappa=kappa)

