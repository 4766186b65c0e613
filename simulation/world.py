"""The simulated car and world: what the bridge's `sim` backend and `fcp sim` drive.

The ego is a kinematic bicycle at its centre of mass (paper Sec. III-D1, the same model the
planner assumes); the other road users move as the scenario says (static, constant velocity,
following the reference path at constant d, or through given states over time — in the scene only
between its first and last state). Pure: no transport, no files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from functools import cached_property

import numpy as np

from common.frenet import ReferencePath, wrap_angle
from common.geometry import box_corners
from common.model import Array, EgoState, ObjectKind, PerceivedObject, RoadUser
from common.scenario import Obstacle, Scenario, Trajectory, Vehicle
from simulation.config import SimConfig

_EPS_TIME = 1e-9  # [s] so that a step landing exactly on the watchdog timeout does not trip it


@dataclass(frozen=True)
class ActuatorCommand:
    """What the car is told: acceleration [m/s²], steering angle δ [rad], the speed it aims at [m/s].

    The simulated car integrates `accel`; `speed_target` is for speed-controlled hardware.
    """

    accel: float
    steer: float
    speed_target: float


@dataclass(frozen=True)
class CarState:
    """Ego at its centre of mass: x, y [m], yaw ψ [rad], speed [m/s], steer δ [rad],
    realised acceleration [m/s²], time t [s]."""

    x: float
    y: float
    yaw: float
    speed: float
    steer: float = 0.0
    accel: float = 0.0
    t: float = 0.0


class CarModel:
    """Kinematic bicycle at the centre of mass with actuator limits.

    β = atan(ℓr/(ℓf+ℓr)·tan δ); ẋ = v cos(ψ+β), ẏ = v sin(ψ+β), ψ̇ = v/ℓr·sin β, v̇ = a.
    Per step the inputs are held, so the path is an arc of curvature sin β/ℓr with arc length
    v·h + a·h²/2 — integrated exactly, not approximately.
    """

    def __init__(self, vehicle: Vehicle, state: CarState, config: SimConfig | None = None):
        self.vehicle = vehicle
        self.config = config or SimConfig()
        self.state = state
        self._actuator_accel = state.accel  # output of the lagged actuator, before the speed limits

    def step(self, accel: float, steer: float, dt: float) -> CarState:
        """Advance by dt [s] towards the commanded acceleration [m/s²] and steering angle [rad]."""
        veh, cfg, st = self.vehicle, self.config, self.state
        target = float(np.clip(steer, -veh.max_steer, veh.max_steer))
        max_change = cfg.steer_rate_max * dt
        delta = st.steer + float(np.clip(target - st.steer, -max_change, max_change))

        # the car's physical braking limit (an emergency stop's; max_decel where the scenario gives none)
        a_cmd = float(np.clip(accel, -veh.brake_limit, veh.max_accel))
        if cfg.accel_time_constant > 0.0:
            self._actuator_accel += (a_cmd - self._actuator_accel) * (1.0 - math.exp(-dt / cfg.accel_time_constant))
        else:
            self._actuator_accel = a_cmd
        v = st.speed
        # The wheels neither reverse nor exceed max_speed: the acceleration that is realised ends the step in range.
        a = self._actuator_accel
        if dt > 0.0:
            a = min(max(a, -v / dt), (veh.max_speed - v) / dt)

        beta = veh.slip_angle(delta)
        arc = v * dt + 0.5 * a * dt * dt
        turn = arc * math.sin(beta) / veh.lr
        course = st.yaw + beta + 0.5 * turn
        chord = arc * np.sinc(turn / (2.0 * np.pi))  # = arc·sin(turn/2)/(turn/2)
        self.state = CarState(
            x=st.x + chord * math.cos(course),
            y=st.y + chord * math.sin(course),
            yaw=float(wrap_angle(st.yaw + turn)),
            speed=min(max(v + a * dt, 0.0), veh.max_speed),
            steer=delta,
            accel=a,
            t=st.t + dt,
        )
        return self.state


class MotionKind(StrEnum):
    STATIC = "static"
    CONSTANT_VELOCITY = "constant_velocity"
    FOLLOW_LANE = "follow_lane"
    TRAJECTORY = "trajectory"


@dataclass(frozen=True)
class TrueObstacle(RoadUser):
    """An obstacle's true state in the map frame (no perception noise); speed along yaw [m/s]."""

    motion: MotionKind

    @cached_property
    def footprint(self) -> Array:
        """True corners (4, 2) in the map frame [m]; computed once per state (a static obstacle keeps
        its state, and the closed loop logs its footprint every control step)."""
        return box_corners(self.x, self.y, self.yaw, self.length, self.width)


@dataclass
class _Actor:
    """Mutable simulation state of one obstacle; follow_lane ones also carry s, d and the direction."""

    state: TrueObstacle
    s: float = 0.0
    d: float = 0.0
    direction: float = 1.0  # +1 towards increasing s, −1 towards decreasing s
    trajectory: Trajectory | None = None
    present: bool = True  # a trajectory's obstacle is in the scene only between its first and last state


class World:
    """The ego car and the scenario's road users on its reference path.

    `step` advances time; the ego integrates at `SimConfig.dt`. Commands are held until a newer
    one arrives; when the last one is older than `watchdog_timeout` (or none came yet) the car
    brakes at max_decel to a stop with the steering held.
    """

    def __init__(self, scenario: Scenario, seed: int | None = None, config: SimConfig | None = None):
        self.scenario = scenario
        source = scenario.source
        if config is None and source is not None and source.steer_rate_max is not None:
            # a converted scenario's car steers no faster than its vehicle type, so its solution stays feasible
            config = SimConfig(steer_rate_max=source.steer_rate_max)
        self.config = config or SimConfig()
        self.ref = ReferencePath(scenario.reference_path.waypoints)
        self.t = 0.0
        self.rng = np.random.default_rng(scenario.seed if seed is None else seed)
        start = scenario.ego.start
        x, y = self.ref.to_cartesian(start.s, start.d)
        yaw = float(self.ref.map_yaw(start.heading, start.s))
        self.car = CarModel(
            scenario.ego.vehicle, CarState(x=float(x), y=float(y), yaw=yaw, speed=start.speed), self.config
        )
        self._actors = [self._place(o) for o in scenario.obstacles]
        self._command: ActuatorCommand | None = None
        self._command_time = -math.inf
        self._clock = 0.0  # the command clock at the end of the last step [s]

    # -- setup ----------------------------------------------------------------------
    def _place(self, o: Obstacle) -> _Actor:
        if o.frenet is not None:
            s, d, heading = o.frenet.s, o.frenet.d, o.frenet.heading
            x, y = (float(c) for c in self.ref.to_cartesian(s, d))
            yaw = float(self.ref.map_yaw(heading, s))
        else:
            assert o.pose is not None  # an obstacle is placed by its Frenet pose or its map pose
            x, y, yaw = o.pose.x, o.pose.y, o.pose.yaw
            s_arr, d_arr = self.ref.to_frenet(np.array([x, y]))
            s, d = float(s_arr), float(d_arr)
            heading = float(self.ref.frenet_heading(yaw, s))
        length, width = o.size
        motion = MotionKind.STATIC if o.motion is None else MotionKind(o.motion.type)
        if isinstance(o.motion, Trajectory):
            state0 = o.motion.at(0.0)
            first = o.motion.states[0] if state0 is None else state0
            trajectory_state = TrueObstacle(
                id=o.id, kind=ObjectKind(o.kind), x=first.x, y=first.y, yaw=float(wrap_angle(first.yaw)),
                speed=first.speed, length=length, width=width, motion=motion,
            )
            return _Actor(state=trajectory_state, trajectory=o.motion, present=state0 is not None)
        speed = 0.0 if o.motion is None else float(o.motion.speed)
        direction = -1.0 if abs(float(wrap_angle(heading))) > math.pi / 2 else 1.0
        if motion is MotionKind.FOLLOW_LANE:
            yaw = self._lane_yaw(s, direction)
        state = TrueObstacle(
            id=o.id, kind=ObjectKind(o.kind), x=x, y=y, yaw=float(wrap_angle(yaw)), speed=speed,
            length=length, width=width, motion=motion,
        )
        return _Actor(state=state, s=s, d=d, direction=direction)

    def _lane_yaw(self, s: float, direction: float) -> float:
        yaw = float(self.ref.heading(s))
        return float(wrap_angle(yaw + (math.pi if direction < 0 else 0.0)))

    # -- time -----------------------------------------------------------------------
    @property
    def watchdog_active(self) -> bool:
        """True when the car brakes for want of a fresh command, as of the end of the last step."""
        return self._command is None or self._clock - self._command_time > self.config.watchdog_timeout + _EPS_TIME

    def step(self, dt_total: float, command: ActuatorCommand | None = None, now: float | None = None) -> None:
        """Advance the world by dt_total [s].

        `command` is the one received since the last step (None: nothing new). `now` is the time
        at the start of this step on the clock commands are received by [s] (default: world time);
        the watchdog compares it, sub-step by sub-step, with the time the last command arrived.
        """
        if dt_total < 0.0:
            raise ValueError(f"dt_total must be ≥ 0, got {dt_total}")
        clock0 = self.t if now is None else now
        if command is not None:
            self._command, self._command_time = command, clock0
        self._clock = clock0 + dt_total
        if dt_total == 0.0:
            return
        n = max(1, math.ceil(dt_total / self.config.dt - 1e-9))
        h = dt_total / n
        t0 = self.t
        veh = self.scenario.ego.vehicle
        for i in range(n):
            age = clock0 + i * h - self._command_time
            if self._command is None or age > self.config.watchdog_timeout + _EPS_TIME:
                self.car.step(-veh.max_decel, self.car.state.steer, h)
            else:
                self.car.step(self._command.accel, self._command.steer, h)
            for actor in self._actors:
                self._advance(actor, h)
        self.t = t0 + dt_total
        self.car.state = replace(self.car.state, t=self.t)
        for actor in self._actors:
            if actor.state.motion is MotionKind.FOLLOW_LANE:
                x, y = (float(c) for c in self.ref.to_cartesian(actor.s, actor.d))
                actor.state = replace(actor.state, x=x, y=y, yaw=self._lane_yaw(actor.s, actor.direction))
            elif actor.trajectory is not None:
                given = actor.trajectory.at(self.t)
                actor.present = given is not None
                if given is not None:
                    actor.state = replace(actor.state, x=given.x, y=given.y, yaw=float(wrap_angle(given.yaw)),
                                          speed=given.speed)

    def _advance(self, actor: _Actor, h: float) -> None:
        st = actor.state
        if st.motion is MotionKind.CONSTANT_VELOCITY:
            actor.state = replace(
                st, x=st.x + st.speed * math.cos(st.yaw) * h, y=st.y + st.speed * math.sin(st.yaw) * h
            )
        elif st.motion is MotionKind.FOLLOW_LANE:
            # The body moves at `speed`; at offset d the path is longer or shorter by (1 − κd).
            def s_dot(s: float) -> float:
                stretch = max(1.0 - float(self.ref.curvature(s)) * actor.d, 0.1)
                return actor.direction * st.speed / stretch

            actor.s += h * s_dot(actor.s + 0.5 * h * s_dot(actor.s))

    # -- observation ------------------------------------------------------------------
    def ego_state(self) -> EgoState:
        st = self.car.state
        return EgoState(x=st.x, y=st.y, yaw=st.yaw, speed=st.speed, steer=st.steer, accel=st.accel, stamp=self.t)

    def ego_footprint(self) -> Array:
        """The ego's true corners (4, 2) in the map frame [m] (box centred at its centre of mass)."""
        st, veh = self.car.state, self.scenario.ego.vehicle
        return box_corners(st.x, st.y, st.yaw, veh.length, veh.width)

    def true_obstacles(self) -> list[TrueObstacle]:
        """Every obstacle in the scene now: true state and footprint, in scenario order."""
        return [a.state for a in self._actors if a.present]

    def perceive(self, rng: np.random.Generator | None = None, noise: bool = True,
                 future: float | None = None) -> list[PerceivedObject]:
        """Objects whose centre lies within perception.range of the ego, with Gaussian noise.

        Position noise σ per axis and heading noise σ from the scenario's perception block; the
        speed is exact. Noise is drawn for every obstacle, in range or not, so the stream of draws
        (and the result for a given seed) does not depend on where the ego is. `noise=False`
        gives the ground truth (still consuming the draws, so later frames are unchanged). `future` [s]: each
        obstacle that follows given states (a CommonRoad trajectory) carries them that far ahead
        (`PerceivedObject.future`, exact: an oracle's prediction).
        """
        rng = self.rng if rng is None else rng
        p = self.scenario.perception
        ego = self.car.state
        out = []
        for actor in self._actors:
            st = actor.state
            draw = rng.normal(0.0, 1.0, 3) * (p.position_noise_std, p.position_noise_std, p.heading_noise_std)
            err = draw if noise else np.zeros(3)
            if not actor.present or math.hypot(st.x - ego.x, st.y - ego.y) > p.range:
                continue
            out.append(
                PerceivedObject(
                    id=st.id, kind=st.kind, x=st.x + float(err[0]), y=st.y + float(err[1]),
                    yaw=float(wrap_angle(st.yaw + err[2])), speed=st.speed, length=st.length, width=st.width,
                    future=None if future is None or actor.trajectory is None else
                    actor.trajectory.future(self.t, future),
                )
            )
        return out
