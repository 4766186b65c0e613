"""The other road users of a scenario and how they move: at a constant velocity, along the lane, or through given
states over time (version 2)."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from common.scenario.poses import FrenetPose, Pose
from common.scenario.ranges import MAX_COORD, MAX_SPEED, MAX_WAYPOINTS, ONE_LINE, TURN, Coordinate, ScenarioModel


class ConstantVelocity(ScenarioModel):
    type: Literal["constant_velocity"]
    speed: float = Field(ge=-MAX_SPEED, le=MAX_SPEED,
                         description=f"along the obstacle's own heading [m/s], within ±{MAX_SPEED:g}")


class FollowLane(ScenarioModel):
    type: Literal["follow_lane"]
    speed: float = Field(ge=0, le=MAX_SPEED,
                         description=f"along the reference path at constant d [m/s], 0 to {MAX_SPEED:g}")


class TrajectoryState(ScenarioModel):
    t: float = Field(ge=0, le=3600.0, description="time [s] of simulated time, 0 to 3600")
    x: Coordinate = Field(description=f"centre [m], within ±{MAX_COORD:g}")
    y: Coordinate = Field(description=f"centre [m], within ±{MAX_COORD:g}")
    yaw: float = Field(ge=-TURN, le=TURN, description="[rad], within ±2π")
    speed: float = Field(0.0, ge=-MAX_SPEED, le=MAX_SPEED, description=f"along yaw [m/s], within ±{MAX_SPEED:g}")


class Trajectory(ScenarioModel):
    """Given states over time (CommonRoad's dynamic obstacles), linear between states (version 2).

    The obstacle is in the scene from the first state's time to the last one's; `pose` is ignored."""

    type: Literal["trajectory"]
    states: list[TrajectoryState] = Field(min_length=1, max_length=MAX_WAYPOINTS,
                                          description=f"1 to {MAX_WAYPOINTS} states, t strictly increasing [s]")
    vanish: bool = Field(True, description="true: gone after the last state (CommonRoad's rule); "
                                           "false: stays at it [-]")

    @model_validator(mode="after")
    def _increasing(self) -> Trajectory:
        t = np.array([s.t for s in self.states])
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            raise ValueError(f"states.{int(bad[0]) + 1}.t must be after the state before it")
        return self

    def at(self, t: float) -> TrajectoryState | None:
        """The interpolated state at time t [s]; None while the obstacle is not in the scene."""
        st = self.states
        if t < st[0].t - 1e-9 or (self.vanish and t > st[-1].t + 1e-9):
            return None
        if t >= st[-1].t:
            return st[-1]
        times = [s.t for s in st]
        i = max(0, int(np.searchsorted(times, t, side="right")) - 1)
        a, b = st[i], st[i + 1]
        w = (t - a.t) / (b.t - a.t)
        dyaw = float((b.yaw - a.yaw + np.pi) % TURN - np.pi)
        return TrajectoryState(t=t, x=a.x + w * (b.x - a.x), y=a.y + w * (b.y - a.y), yaw=a.yaw + w * dyaw,
                               speed=a.speed + w * (b.speed - a.speed))

    def future(self, t: float, horizon: float) -> NDArray[np.float64] | None:
        """The given centre positions from time t [s] on for `horizon` [s]: rows (τ [s] after t, x, y [m]), the
        state at t first, then every given state within the horizon, then the one at t + horizon where the
        trajectory goes on (between the rows the obstacle moves linearly, as `at` has it); the last state held
        without `vanish`. None while the obstacle is not in the scene."""
        now = self.at(t)
        if now is None:
            return None
        rows = [(0.0, now.x, now.y)]
        rows += [(st.t - t, st.x, st.y) for st in self.states if t + 1e-9 < st.t < t + horizon - 1e-9]
        end = self.at(t + horizon)
        if end is not None and horizon > 1e-9:
            rows.append((horizon, end.x, end.y))
        out = np.array(rows, dtype=np.float64)
        out.flags.writeable = False
        return out


Motion = Annotated[ConstantVelocity | FollowLane | Trajectory, Field(discriminator="type")]

_DEFAULT_SIZE = {"vehicle": (4.5, 1.8), "pedestrian": (0.5, 0.5)}


class Obstacle(ScenarioModel):
    id: str = Field(min_length=1, max_length=200, pattern=ONE_LINE,
                    description="unique in the scenario, 1 to 200 characters on one line")
    kind: Literal["vehicle", "pedestrian"]
    pose: Pose | None = None
    frenet: FrenetPose | None = None
    length: float | None = Field(None, ge=0.01, le=500.0, description="[m], 0.01 to 500 (a static obstacle "
                                 "may be a long one); vehicles 4.5, pedestrians 0.5")
    width: float | None = Field(None, ge=0.01, le=100.0,
                                description="[m], 0.01 to 100; vehicles 1.8, pedestrians 0.5")
    motion: Motion | None = None

    @model_validator(mode="after")
    def _one_position(self) -> Obstacle:
        if (self.pose is None) == (self.frenet is None):
            raise ValueError("exactly one of 'pose' and 'frenet' is required")
        return self

    @property
    def size(self) -> tuple[float, float]:
        """(length, width) [m], the kind's default where not given."""
        dl, dw = _DEFAULT_SIZE[self.kind]
        return (self.length or dl, self.width or dw)

    @property
    def speed(self) -> float:
        """Speed of its motion (a trajectory's first state's), 0 when static [m/s]."""
        if self.motion is None:
            return 0.0
        if isinstance(self.motion, Trajectory):
            return abs(self.motion.states[0].speed)
        return abs(self.motion.speed)

