"""Scenario files (`fcp-scenario/2`, and `fcp-scenario/1` as before): the pydantic model of `scenario.schema.json`.

Field names and defaults follow the schema exactly. SI units, radians; Frenet d is
positive to the left of the reference path.

Version 2 adds what real roads need (CommonRoad scenarios convert to it, `common/commonroad/`):
road limits varying along s (`road.profile`), obstacles following given states over time
(`motion.type = "trajectory"`), a goal region along s with a time window and a speed interval
(`goal.s_max`, `goal.time`, `goal.speed`) and where the scenario came from (`source`). A
`fcp-scenario/1` file loads unchanged; using a version-2 field in one names the field.

The blocks of a file, one module each: `ranges` (the ranges every field keeps to, the blocks' base model), `road`
(the route and the road limits), `poses`, `vehicle` (the one vehicle type), `obstacles` (the other road users and
their motions), `goal` (the goal region and a timed goal's pace), `document` (the scenario itself and the checks
across its blocks) and `loading` (a file or a decoded document, validated).
"""

from common.scenario.document import FORMAT, FORMATS, Ego, Perception, Randomize, Scenario, Source
from common.scenario.goal import PACE_DECEL, PACE_FLOOR, PACE_MIN, REGION_MARGIN, WINDOW_MARGIN, Goal, Interval
from common.scenario.loading import ScenarioError, load_scenario, parse_scenario
from common.scenario.obstacles import ConstantVelocity, FollowLane, Motion, Obstacle, Trajectory, TrajectoryState
from common.scenario.poses import FrenetPose, FrenetState, Pose
from common.scenario.ranges import (
    MAX_COORD,
    MAX_LATERAL,
    MAX_OBSTACLES,
    MAX_ROUTE,
    MAX_SPEED,
    MAX_WAYPOINTS,
    MIN_SPACING,
    ONE_LINE,
    TURN,
    Coordinate,
    Lateral,
)
from common.scenario.road import ReferencePathSpec, Road, RoadProfile
from common.scenario.vehicle import FULL_SIZE_LENGTH, Vehicle

__all__ = [
    "FORMAT", "FORMATS", "FULL_SIZE_LENGTH", "MAX_COORD", "MAX_LATERAL", "MAX_OBSTACLES", "MAX_ROUTE", "MAX_SPEED",
    "MAX_WAYPOINTS", "MIN_SPACING", "ONE_LINE", "PACE_DECEL", "PACE_FLOOR", "PACE_MIN", "REGION_MARGIN", "TURN",
    "WINDOW_MARGIN", "ConstantVelocity", "Coordinate", "Ego", "FollowLane", "FrenetPose", "FrenetState", "Goal",
    "Interval", "Lateral", "Motion", "Obstacle", "Perception", "Pose", "Randomize", "ReferencePathSpec", "Road",
    "RoadProfile", "Scenario", "ScenarioError", "Source", "Trajectory", "TrajectoryState", "Vehicle",
    "load_scenario", "parse_scenario",
]
