"""The route and the road along it: the reference path's waypoints, the road limits (varying along s in version 2)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from common.model import RoadLimits
from common.scenario.ranges import (
    MAX_COORD,
    MAX_ROUTE,
    MAX_WAYPOINTS,
    MIN_SPACING,
    Coordinate,
    Lateral,
    ScenarioModel,
)


class ReferencePathSpec(ScenarioModel):
    waypoints: list[tuple[Coordinate, Coordinate]] = Field(
        min_length=2, max_length=MAX_WAYPOINTS,
        description=f"global route as [x, y] map-frame points [m]: 2 to {MAX_WAYPOINTS} points, each "
                    f"coordinate within ±{MAX_COORD:g} m, consecutive points at least {MIN_SPACING:g} m "
                    f"apart, the polyline at most {MAX_ROUTE:g} m long",
    )

    @model_validator(mode="after")
    def _spans_a_length(self) -> ReferencePathSpec:
        step = np.linalg.norm(np.diff(np.asarray(self.waypoints, dtype=float), axis=0), axis=1)
        close = np.flatnonzero(step < MIN_SPACING)
        if len(close):
            i = int(close[0])
            raise ValueError(f"waypoints {i} and {i + 1} coincide (closer than {MIN_SPACING:g} m); "
                             "the route must span a positive length")
        if step.sum() > MAX_ROUTE:
            raise ValueError(f"the route is {step.sum():.0f} m long, at most {MAX_ROUTE:g} m")
        return self

    @property
    def length(self) -> float:
        """Length of the waypoint polyline [m]; the spline through the points is at least as long."""
        return float(np.linalg.norm(np.diff(np.asarray(self.waypoints, dtype=float), axis=0), axis=1).sum())



class RoadProfile(ScenarioModel):
    """Road limits that vary along s: linear between rows, held beyond the first and last (version 2)."""

    s: list[Annotated[float, Field(ge=-MAX_ROUTE, le=2 * MAX_ROUTE)]] = Field(
        min_length=1, max_length=MAX_WAYPOINTS,
        description=f"stations along the reference path [m], strictly increasing, within -{MAX_ROUTE:g} to "
                    f"{2 * MAX_ROUTE:g}, 1 to {MAX_WAYPOINTS} rows")
    right: list[Lateral] = Field(description="lowest drivable d at each station [m], within ±100")
    left: list[Lateral] = Field(description="highest drivable d at each station [m], within ±100, above right")

    @model_validator(mode="after")
    def _rows(self) -> RoadProfile:
        if not len(self.s) == len(self.right) == len(self.left):
            raise ValueError(f"s, right and left need one value per row ({len(self.s)}, {len(self.right)}, "
                             f"{len(self.left)} given)")
        bad = np.flatnonzero(np.diff(self.s) <= 0.0)
        if bad.size:
            raise ValueError(f"s must increase strictly (row {int(bad[0]) + 1})")
        narrow = np.flatnonzero(np.asarray(self.right) >= np.asarray(self.left))
        if narrow.size:
            raise ValueError(f"row {int(narrow[0])}: right must be below left")
        return self


class Road(ScenarioModel):
    right_limit: float = Field(ge=-100.0, le=100.0, description="lowest drivable d [m], within ±100; with a "
                                                                 "profile, at most its lowest right value")
    left_limit: float = Field(ge=-100.0, le=100.0, description="highest drivable d [m], within ±100; with a "
                                                                "profile, at least its highest left value")
    lane_width: float = Field(3.5, ge=0.05, le=20.0, description="width of one lane [m], 0.05 to 20")
    profile: RoadProfile | None = Field(None, description="limits varying along s [m] (version 2); "
                                                          "right_limit/left_limit are then its envelope")

    @model_validator(mode="after")
    def _ordered(self) -> Road:
        if self.right_limit >= self.left_limit:
            raise ValueError("right_limit must be below left_limit")
        p = self.profile
        if p is not None and (min(p.right) < self.right_limit or max(p.left) > self.left_limit):
            raise ValueError(f"profile reaches [{min(p.right):g}, {max(p.left):g}] m, beyond right_limit/left_limit "
                             f"[{self.right_limit:g}, {self.left_limit:g}] m")
        return self

    def limits(self) -> RoadLimits:
        """The planner's road limits (varying along s with a profile)."""
        if self.profile is None:
            return RoadLimits(right=self.right_limit, left=self.left_limit)
        return RoadLimits(right=self.right_limit, left=self.left_limit,
                          profile=tuple(zip(self.profile.s, self.profile.right, self.profile.left, strict=True)))
