"""The ranges the scenario's fields keep to, and the base model of every block of a scenario file."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class ScenarioModel(BaseModel):
    """A block of a scenario file: frozen, no field it does not name."""

    # NaN and ±Infinity are never a position, size or rate: every float field refuses them
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# Ranges shared by the scenario's fields: a map of ±1000 km; a route up to 20 km (the reference path
# is sampled every 1 cm when it is built); sizes from a 1/10-scale car to a 30 m articulated bus;
# speeds up to 100 m/s; angles within one turn either way.
MAX_COORD = 1.0e6  # [m]
MAX_ROUTE = 2.0e4  # [m]
MAX_WAYPOINTS = 100_000
MAX_OBSTACLES = 10_000
MIN_SPACING = 1.0e-3  # [m] between consecutive waypoints: closer ones make the spline ill-conditioned
MAX_SPEED = 100.0  # [m/s]
MAX_LATERAL = 1000.0  # [m] |d| of anything placed in the Frenet frame
TURN = 2.0 * np.pi  # [rad]
Coordinate = Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD)]
ONE_LINE = r"^[^\r\n]*$"  # a name or id is printed inside one-line messages
Lateral = Annotated[float, Field(ge=-100.0, le=100.0)]
