"""Config fields that carry their unit, so that no field goes without one (STYLE.md: units in every field
description). ``positive(2.0, "stop this far before a blocked knot", "m")`` is
``Field(2.0, gt=0, description="stop this far before a blocked knot [m]")``; `non_negative` is the same
with ``ge=0``. Other bounds and non-numeric fields keep `pydantic.Field`.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field


def positive(default: float, description: str, unit: str) -> Any:
    """A field > 0 with its default, what it means and its unit (shown as `description [unit]`)."""
    return Field(default, gt=0, description=f"{description} [{unit}]")


def non_negative(default: float, description: str, unit: str) -> Any:
    """A field ≥ 0 with its default, what it means and its unit (shown as `description [unit]`)."""
    return Field(default, ge=0, description=f"{description} [{unit}]")
