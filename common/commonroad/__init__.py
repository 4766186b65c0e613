"""CommonRoad scenarios → `fcp-scenario/2`, and driven trajectories → CommonRoad solutions.

Needs the optional extra (`pip install -e ".[commonroad]"`: commonroad-io, commonroad-route-planner,
commonroad-drivability-checker). Nothing imports this package at its own import time: `common/usage.py` loads it
for a `.xml` scenario, `fcp convert` and `fcp bench commonroad` when they run. It is the one package that reads
commonroad-io's objects: every form the format allows (2018b and 2020a files alike, through commonroad-io's reader)
is read here or refused with one line naming the file and the field.

One planning problem becomes one drive along one reference path (`convert`; `convert_all`: every problem of the
file, each its own drive, and `write_solutions` puts them in one solution file, as CommonRoad's checker wants every
problem solved). Its modules, in the order a conversion uses them:

- `reader`: the XML file through commonroad-io's reader, its planning problems' ids;
- `values`: a state's values (exact, intervals at their centre, shapes at their centroid, a shape's box);
- `road`: the reference path (the route planner's, kinks rounded, extended at both ends), the road limits along s,
  the speed limit;
- `obstacles`: the scenario's obstacles from the planning problem's start on;
- `goal`: the goal region along the path, its time window and speed interval (a region beside the road named);
- `vehicle_types`, `conversion`: the ego's CommonRoad vehicle type, and the planning problem as a scenario;
- `solutions`: the drives as a CommonRoad solution file, and CommonRoad's checker on it.
"""

import warnings

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # the CommonRoad packages warn about optional dependencies at import
    from common.commonroad.conversion import Conversion, convert, convert_all
    from common.commonroad.goal import GOAL_SAMPLING, off_road_goal
    from common.commonroad.obstacles import DOMAIN_MARGIN, PEDESTRIAN_TYPES, STILL
    from common.commonroad.reader import planning_problem_ids, read
    from common.commonroad.road import (
        BEND_WINDOW,
        CENTRE_FRACTION,
        EXTEND_AHEAD,
        EXTEND_BACK,
        MIN_RADIUS,
        RESAMPLE_STEP,
        STATION_STEP,
    )
    from common.commonroad.solutions import (
        check_solution,
        endless_lane_section,
        ks_states,
        write_solution,
        write_solutions,
    )
    from common.commonroad.vehicle_types import DEFAULT_VEHICLE_TYPE, VehicleType, vehicle_type

__all__ = [
    "BEND_WINDOW", "CENTRE_FRACTION", "DEFAULT_VEHICLE_TYPE", "DOMAIN_MARGIN", "EXTEND_AHEAD", "EXTEND_BACK",
    "GOAL_SAMPLING", "MIN_RADIUS", "PEDESTRIAN_TYPES", "RESAMPLE_STEP", "STATION_STEP", "STILL", "Conversion",
    "VehicleType", "check_solution", "convert", "convert_all", "endless_lane_section", "ks_states", "off_road_goal",
    "planning_problem_ids", "read", "vehicle_type", "write_solution", "write_solutions",
]
