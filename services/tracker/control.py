"""Path and speed tracking: speed PID with the profile's acceleration as feedforward and a jerk-limited
command, pure pursuit at the centre of mass for the steering. Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.model import EgoState, Path
from common.scenario import Vehicle
from services.tracker.config import TrackerConfig
from services.tracker.profile import (
    SpeedDecision,
    SpeedProfile,
)

MUST_BRAKE = 1.25
"""A profile braking beyond this many times comfort_decel at the ego's place is a stop it must make now
(`_stop` goes beyond comfort only where it must, and a knot's snapping adds up to ~1/8 to a comfortable one)."""
MUST_BRAKE_SHARE = 0.8
"""… or beyond this share of the car's max_decel, if that is less: on a car whose max_decel is not far above
comfort_decel (the MuSHR car: 2.5 against 2 m/s²) the comfort bound alone would never count as a must."""


# -- control ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Control:
    """Actuation: acceleration [m/s²], steering angle δ [rad], and the profile speed aimed at [m/s]."""

    accel: float
    steer: float
    speed_target: float


@dataclass(frozen=True)
class PathPoint:
    """Foot point of a map point on the path polyline: s [m], map x, y [m], segment index, and the
    point's signed offset from the path [m] (left positive)."""

    s: float
    x: float
    y: float
    segment: int
    offset: float


def project(path: Path, x: float, y: float) -> PathPoint:
    """Nearest point of the path polyline to (x, y); before the first / past the last knot the end
    segments extend straight, so an ego slightly behind the path's start still gets s < s_0."""
    pts = np.c_[path.x, path.y]
    a, seg = pts[:-1], np.diff(pts, axis=0)
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-18)
    q = np.array([x, y], dtype=float)
    u = np.clip(np.einsum("ij,ij->i", q - a, seg) / seg_len2, 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(a + u[:, None] * seg - q, axis=1)))
    uk = float(np.dot(q - a[k], seg[k]) / seg_len2[k])
    lo = -math.inf if k == 0 else 0.0
    hi = math.inf if k == len(seg) - 1 else 1.0
    uk = min(max(uk, lo), hi)
    foot = a[k] + uk * seg[k]
    rel = q - foot
    norm = math.sqrt(seg_len2[k])
    offset = float(seg[k][0] * rel[1] - seg[k][1] * rel[0]) / norm
    s = float(path.s[k] + uk * (path.s[k + 1] - path.s[k]))
    return PathPoint(s=s, x=float(foot[0]), y=float(foot[1]), segment=k, offset=offset)


def _lookahead_point(path: Path, foot: PathPoint, distance: float) -> tuple[float, float]:
    """The point `distance` [m] of arc length ahead of the foot point, the last segment extended."""
    pts = np.c_[path.x, path.y]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    k = foot.segment
    target = arc[k] + math.hypot(foot.x - pts[k, 0], foot.y - pts[k, 1]) + distance
    if target <= arc[-1]:
        return float(np.interp(target, arc, pts[:, 0])), float(np.interp(target, arc, pts[:, 1]))
    end = pts[-1] - pts[-2]
    end = end / max(float(np.linalg.norm(end)), 1e-12)
    p = pts[-1] + (target - arc[-1]) * end
    return float(p[0]), float(p[1])


def pure_pursuit_steer(
    ego: EgoState, path: Path, vehicle: Vehicle, config: TrackerConfig, foot: PathPoint | None = None
) -> float:
    """Steering angle δ [rad] by pure pursuit at the centre of mass.

    The lookahead point lies ℓd = max(lookahead_min, lookahead_gain·v) of arc length ahead of the
    foot point. The circle through the centre of mass, tangent to its velocity direction ψ+β and
    through that point, has curvature κ = 2 sin α/D (α the angle from ψ+β to the point, D its
    distance); the centre of mass turns with curvature sin β/ℓr, so sin β = κ·ℓr and
    δ = atan(tan β·(ℓf+ℓr)/ℓr). β follows δ instantly in the kinematic model, so β is the one the
    new δ produces: the equation sin β/ℓr = 2 sin(α₀ − β)/D (α₀ from the yaw ψ) is solved for β,
    rather than taking β from the measured δ, which would feed δ back into itself with gain
    2ℓr/D > 1 and chatter.

    Why pure pursuit: the FCP path is already smooth and kinematically feasible (it comes from the
    same bicycle model with curvature limits), so a geometric tracker needs no model of its own;
    it is robust to speed and to noise, and it has one gain, the lookahead.
    """
    foot = foot or project(path, ego.x, ego.y)
    ld = max(config.lookahead_min, config.lookahead_gain * max(ego.speed, 0.0))
    px, py = _lookahead_point(path, foot, ld)
    dist = max(math.hypot(px - ego.x, py - ego.y), 1e-6)
    alpha0 = math.atan2(py - ego.y, px - ego.x) - ego.yaw
    alpha0 = math.atan2(math.sin(alpha0), math.cos(alpha0))
    lr, ratio = vehicle.lr, vehicle.slip_ratio
    beta_max = vehicle.slip_angle(vehicle.max_steer)

    def residual(beta: float) -> float:
        return math.sin(beta) / lr - 2.0 * math.sin(alpha0 - beta) / dist

    lo, hi = -beta_max, beta_max
    if residual(lo) >= 0.0:
        beta = lo
    elif residual(hi) <= 0.0:
        beta = hi
    else:
        for _ in range(48):  # bisection: residual increases with β on the bracket
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if residual(mid) < 0.0 else (lo, mid)
        beta = 0.5 * (lo + hi)
    delta = math.atan(math.tan(beta) / ratio)
    return float(np.clip(delta, -vehicle.max_steer, vehicle.max_steer))


class Controller:
    """Speed PID (feedforward: the profile's acceleration) and pure-pursuit steering, with the
    commanded acceleration's rate bounded (jerk-limited command stream).

    State: the PID integrator, with conditional integration so it does not wind up while the
    acceleration is saturated (by the actuator or by the jerk bound), and the last command.

    The command's rise is bounded by jerk_max and its fall by jerk_min per step, so that the profile's
    acceleration steps (it is piecewise constant along s) and the replanned profiles reach the
    car as ramps. The ramps lag: the profile is read speed_preview ahead of the ego, which
    centres the lag on the profile's steps. Emergency: when the ego is faster than the profile
    at its own place by more than emergency_speed_margin (a stop or a yield it cannot make
    within the comfort bound, a late conflict stop), the fall is bounded by emergency_jerk
    instead, so the ego brakes up to max_decel at once (up to the car's physical limit on a profile that needs it,
    `SpeedProfile.emergency`); when the profile itself brakes beyond
    MUST_BRAKE·comfort_decel (or MUST_BRAKE_SHARE·max_decel) there, the command steps to that braking at once.
    Past the profile's rest point the braking is fed forward from the ego's own place. A brake
    beyond comfort_decel that a profile without a stop no longer needs is let off at brake_release_jerk, down to
    comfort_decel.
    """

    def __init__(self, vehicle: Vehicle, config: TrackerConfig | None = None):
        self.vehicle = vehicle
        self.config = config or TrackerConfig()
        self._integral = 0.0  # ∫(v_ref − v) dt [m]
        self._accel: float | None = None  # last commanded acceleration [m/s²]
        self.emergency = False  # the last step braked beyond the comfort jerk

    def reset(self) -> None:
        self._integral = 0.0
        self._accel = None
        self.emergency = False

    def _range(self, ego: EgoState, v_here: float, a_here: float, dt: float,
               stopping: bool = False, brake: float | None = None) -> tuple[float, float]:
        """Accelerations reachable this step [m/s²]: the actuator's limits within the jerk bounds; `brake` [m/s²]
        the braking limit (max_decel, the car's physical limit on an emergency profile)."""
        cfg, veh = self.config, self.vehicle
        brake = veh.max_decel if brake is None else brake
        prev = float(ego.accel) if self._accel is None else self._accel
        prev = min(max(prev, -brake), veh.max_accel)
        behind = ego.speed > v_here + cfg.emergency_speed_margin
        # a profile braking beyond comfort here is a stop it must make now (it is replanned from the ego's
        # speed, so the speed gap stays small): a ramp into it at the comfort jerk would overrun the stop, by
        # over a metre from 6 m/s with a stop 8 m ahead. The command steps to the profile's braking at once.
        must = a_here < -min(MUST_BRAKE * cfg.comfort_decel, MUST_BRAKE_SHARE * veh.max_decel) + 1e-6
        self.emergency = behind or must
        fall = (cfg.emergency_jerk if behind else cfg.jerk_min) * dt
        lo = max(prev - fall, -brake)
        if must:
            lo = min(lo, max(a_here, -brake))
        if not behind and not must:
            # come to rest at constant jerk: |a| ≤ √(2·jerk_max·v) reaches a = 0 as v reaches 0 (its rise is
            # exactly jerk_max, the bound on rises), instead of the step to 0 a braking car makes when it
            # stops; ≈ 0.15 m more to stop from 2 m/s², well inside stop_margin. Not in a stop that must brake
            # beyond comfort: the bound binds below v = a²/(2·jerk_max), 14 m/s at 6.5 m/s², and would
            # overrun such a stop by metres (5 m from 15 m/s)
            lo = max(lo, -math.sqrt(2.0 * cfg.jerk_max * max(ego.speed, 0.0)))
        rise = prev + cfg.jerk_max * dt
        if not stopping and prev < -cfg.comfort_decel and a_here > -cfg.comfort_decel and ego.speed <= v_here + 1e-6:
            # a brake harder than comfort, once a profile that does not stop no longer needs it (the ego is not
            # faster than the profile here and the profile brakes within comfort), is let off at brake_release_jerk,
            # down to comfort_decel: at the comfort jerk, braking from max_decel would go
            # on for seconds (a cut-in braked for, then followed); on the way to rest the comfort jerk holds
            rise = max(rise, min(prev + cfg.brake_release_jerk * dt, -cfg.comfort_decel))
        return lo, min(rise, veh.max_accel)

    def step(self, ego: EgoState, path: Path, profile: SpeedProfile, dt: float, ceiling: float | None = None) -> Control:
        """One control step of dt [s] for the ego on `path` with `profile`; `ceiling` [m/s²] bounds the command
        from above (a stop that must not speed up on its way)."""
        cfg, veh = self.config, self.vehicle
        foot = project(path, ego.x, ego.y)
        s_ref = foot.s + max(ego.speed, 0.0) * cfg.speed_preview
        v_ref = profile.speed_at(s_ref)
        v_here = profile.speed_at(foot.s)
        # a fallback brakes at comfort_decel, a little beyond it where its rest snaps back to a knot: not a must
        a_here = 0.0 if profile.decision is SpeedDecision.FALLBACK else profile.accel_at(foot.s)
        # the physical envelope only for a stop the normal one cannot make (`SpeedProfile.emergency`)
        brake = veh.brake_limit if profile.emergency else veh.max_decel
        lo, hi = self._range(ego, v_here, a_here, dt, stopping=profile.stop_s is not None, brake=brake)
        if ceiling is not None:
            hi = min(hi, ceiling)
            lo = min(lo, hi)
        error = v_ref - ego.speed
        integral = self._integral + error * dt
        if cfg.speed_ki > 0.0:
            bound = cfg.integral_limit / cfg.speed_ki
            integral = min(max(integral, -bound), bound)
        feedforward = profile.accel_at(s_ref)
        if profile.stop_s is not None and s_ref >= profile.stop_s:
            # the preview reaches past the profile's rest (0 m/s² there) and would drop the braking the stop
            # needs: read it at the ego's own place
            feedforward = min(feedforward, profile.accel_at(foot.s))
        if v_here <= 1e-6 < ego.speed:
            # at rest where the ego is (it reached or overran the stop): brake as hard as the car can, the
            # jerk bounds shaping it; a profile at rest has no acceleration left to feed forward
            feedforward = -veh.max_decel
        raw = feedforward + cfg.speed_kp * error + cfg.speed_ki * integral
        accel = min(max(raw, lo), hi)
        if accel == raw or (raw > accel) != (error > 0.0):
            self._integral = integral
        else:  # saturated and the error pushes further out: keep the integrator where it was
            raw = feedforward + cfg.speed_kp * error + cfg.speed_ki * self._integral
            accel = min(max(raw, lo), hi)
        self._accel = accel
        steer = pure_pursuit_steer(ego, path, veh, cfg, foot)
        return Control(accel=accel, steer=steer, speed_target=v_ref)

