"""Fields that carry their unit, so that no field goes without one (STYLE.md: units in every field
description). ``positive(2.0, "stop this far before a blocked knot", "m")`` is
``Field(2.0, gt=0, description="stop this far before a blocked knot [m]")``; `non_negative` is the same
with ``ge=0``. Other bounds and non-numeric fields keep `pydantic.Field`. A plain value whose description is its
unit alone (a message's coordinate, a report's acceleration) is one of the types below: `x: Metres`.
`VehicleScaled` is the base of a config whose defaults are for a full-size car and scale with the car's length
(`scaled`, `for_vehicle`).
"""

from __future__ import annotations

from typing import Annotated, Any, Protocol, Self

from pydantic import BaseModel, ConfigDict, Field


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


class _Sized(Protocol):
    @property
    def scale(self) -> float:
        """The car's length against a 4.5 m car (`common.scenario.Vehicle.scale`)."""
        ...


class VehicleScaled(BaseModel):
    """A config whose defaults are for a full-size car: `scaled(k)` gives a car k times its size, and
    `for_vehicle` the defaults for one vehicle (what a stage's node and the in-process pipeline both start from)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def scaled(self, k: float) -> Self:
        """A copy for a car k times the full-size one (each config says which of its fields are lengths)."""
        raise NotImplementedError(f"{type(self).__name__}.scaled")

    @classmethod
    def for_vehicle(cls, vehicle: _Sized) -> Self:
        """The defaults scaled to the vehicle's size (its length against a 4.5 m car)."""
        base = cls()
        return base if vehicle.scale == 1.0 else base.scaled(vehicle.scale)
