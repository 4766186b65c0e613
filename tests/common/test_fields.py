"""common/fields.py: config fields that carry their unit."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, ConfigDict, ValidationError

from common.fields import VehicleScaled, non_negative, positive
from common.scenario import Vehicle


class Example(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    timeout: float = positive(0.3, "older than this is stale", "s")
    margin: float = non_negative(0.0, "grown by this", "m")


def test_the_unit_ends_the_description_and_the_default_holds():
    fields = Example.model_fields
    assert fields["timeout"].description == "older than this is stale [s]"
    assert fields["margin"].description == "grown by this [m]"
    assert Example() == Example(timeout=0.3, margin=0.0)


@pytest.mark.parametrize(("values", "bad"), [({"timeout": 0.0}, "timeout"), ({"margin": -0.1}, "margin")])
def test_the_bounds_are_enforced(values, bad):
    with pytest.raises(ValidationError, match=bad):
        Example(**values)
    Example(timeout=1e-9, margin=0.0)


class Lengths(VehicleScaled):
    gap: float = positive(2.0, "a length", "m")
    timeout: float = positive(0.3, "not a length", "s")

    def scaled(self, k: float) -> Lengths:
        return self.model_copy(update={"gap": self.gap * k})


def test_a_vehicle_scaled_config_is_the_defaults_scaled_to_the_car():
    full, mushr = Vehicle(), Vehicle(length=0.45, width=0.25, lf=0.15, lr=0.15)
    assert Lengths.for_vehicle(full) == Lengths()  # a full-size car: the defaults
    small = Lengths.for_vehicle(mushr)
    assert small.gap == pytest.approx(2.0 * mushr.scale) and small.timeout == 0.3
    with pytest.raises(ValidationError):
        Lengths(gap=1.0, extra=1.0)  # extra="forbid" comes with the base


def test_a_config_without_its_own_scaling_says_so():
    class Unscaled(VehicleScaled):
        gap: float = positive(2.0, "a length", "m")

    with pytest.raises(NotImplementedError, match="Unscaled.scaled"):
        Unscaled.for_vehicle(Vehicle(length=0.45, width=0.25, lf=0.15, lr=0.15))
