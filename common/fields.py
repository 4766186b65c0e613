"""Fields that carry their unit, so that no field goes without one (STYLE.md: units in every field
description). ``positive(2.0, "stop this far before a blocked knot", "m")`` is
``Field(2.0, gt=0, description="stop this far before a blocked knot [m]")``; `non_negative` is the same
with ``ge=0``. Other bounds and non-numeric fields keep `pydantic.Field`. A plain value whose description is its
unit alone (a message's coordinate, a report's acceleration) is one of the types below: `x: Metres`.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field


def positive(default: float, description: str, unit: str) -> Any:
    """A field > 0 with its default, what it means and its unit (shown as `description [unit]`)."""
    return Field(default, gt=0, description=f"{description} [{unit}]")


def non_negative(default: float, description: str, unit: str) -> Any:
    """A field ≥ 0 with its default, what it means and its unit (shown as `description [unit]`)."""
    return Field(default, ge=0, description=f"{description} [{unit}]")


Metres = Annotated[float, Field(description="[m]")]
Radians = Annotated[float, Field(description="[rad]")]
MetresPerSecond = Annotated[float, Field(description="[m/s]")]
Acceleration = Annotated[float, Field(description="[m/s²]")]
Jerk = Annotated[float, Field(description="[m/s³]")]
