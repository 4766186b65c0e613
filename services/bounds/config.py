"""Configuration of the Boundary Generator (BG), paper Sec. III-C."""

from __future__ import annotations

from typing import Self

from pydantic import ConfigDict, Field

from common.fields import VehicleScaled, non_negative


class BoundsConfig(VehicleScaled):
    """Extra clearances of the corridor. Length defaults are for a full-size car."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    road_margin: float = non_negative(0.2,
        "clearance from the road edges: the corridor bounds the ego's width, this keeps its corners on the road "
        "when it is yawed against the path (ℓ/2·sin φ = 0.2 m for a 4.5 m car at φ ≈ 0.09 rad); below the "
        "Decision Governor's kept_gap_margin, so a gap that fits there (even a kept one) leaves an open corridor", "m")
    ego_margin: float = non_negative(0.0, "extra clearance added to the ego half-width", "m")
    longitudinal_dilation: bool = Field(
        True,
        description="widen every obstacle's bounds along s by the ego half-length ℓ/2 [m], so the bounds "
        "hold for the whole footprint and not only for the reference point (the paper's Algorithm 1 "
        "leaves this to the safety buffers; a pedestrian's or a crossing car's box has none along s)",
    )

    def scaled(self, k: float) -> Self:
        """A copy with every length multiplied by k (k = 0.1 for the 1/10-scale MuSHR car)."""
        return self.model_copy(update={"road_margin": self.road_margin * k, "ego_margin": self.ego_margin * k})
