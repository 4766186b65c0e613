"""Speed planning and control downstream of the path planner (the paper's path-speed decomposition).

`plan_speed` turns the local path into a speed profile: curvature, stop and fallback limits by
forward/backward passes, then a choice among candidate profiles against the dynamic obstacles'
predictions, after the multi-profile speed planner the paper cites (MPQP, Añon et al. 2024).
`Controller` tracks path and profile: a speed PID with the profile's acceleration as feedforward,
and pure pursuit at the centre of mass for the steering. Pure: no transport, no files.

The pieces: `profile.py` (profiles and passes), `conflicts.py` (dynamic obstacles), `stops.py` (the first static
obstacle on the path, a blocked path's stop), `keep_out.py` (the path held out of a car's band), `speed.py`
(`plan_speed`, `SpeedPlanner`), `control.py` (`Controller`); this module is their one import point.
"""

from __future__ import annotations

from services.tracker.control import (
    Control,
    Controller,
    PathPoint,
    project,
    pure_pursuit_steer,
)
from services.tracker.profile import (
    SpeedDecision,
    SpeedProfile,
)
from services.tracker.speed import (
    SpeedPlanner,
    plan_speed,
)
from services.tracker.stops import StaticHit, first_static_hit, stop_point

__all__ = [
    "Control",
    "Controller",
    "PathPoint",
    "SpeedDecision",
    "SpeedPlanner",
    "SpeedProfile",
    "StaticHit",
    "first_static_hit",
    "plan_speed",
    "project",
    "pure_pursuit_steer",
    "stop_point",
]
