"""Poses in a scenario: in the map frame, and in the Frenet frame of the reference path."""

from __future__ import annotations

from pydantic import Field

from common.scenario.ranges import MAX_COORD, MAX_LATERAL, MAX_ROUTE, MAX_SPEED, TURN, Coordinate, ScenarioModel


class FrenetPose(ScenarioModel):
    s: float = Field(ge=-MAX_ROUTE, le=2 * MAX_ROUTE,
                     description=f"along the reference path [m], -{MAX_ROUTE:g} to {2 * MAX_ROUTE:g}")
    d: float = Field(ge=-MAX_LATERAL, le=MAX_LATERAL,
                     description=f"lateral, left positive [m], within ±{MAX_LATERAL:g}")
    heading: float = Field(0.0, ge=-TURN, le=TURN, description="relative to the path tangent [rad], within ±2π")


class FrenetState(FrenetPose):
    speed: float = Field(0.0, ge=0, le=MAX_SPEED, description=f"[m/s], 0 to {MAX_SPEED:g}")



class Pose(ScenarioModel):
    x: Coordinate = Field(description=f"[m], within ±{MAX_COORD:g}")
    y: Coordinate = Field(description=f"[m], within ±{MAX_COORD:g}")
    yaw: float = Field(0.0, ge=-TURN, le=TURN, description="[rad], within ±2π")

