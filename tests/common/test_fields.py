"""common/fields.py: config fields that carry their unit."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, ConfigDict, ValidationError

from common.fields import non_negative, positive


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
