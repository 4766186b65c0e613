"""Configuration of the Decision Governor (DG), paper Sec. III-B."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field


class DecisionConfig(BaseModel):
    """Decision-tree parameters (paper Fig. 3). Length defaults are for a full-size car."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: Literal["cost", "risk", "hysteresis"] = Field(
        "cost", description="what to do when both gaps fit: cheaper gap, risk term, or cheaper gap with memory [-]"
    )
    gap_margin: float = Field(
        0.2, ge=0, description="clearance a gap needs beyond the ego width to fit [m]"
    )
    w_deviation: float = Field(
        1.0,
        ge=0,
        description="cost per metre of lateral deviation of the ego's reference point from d=0 "
        "needed to use a gap [1/m]",
    )
    w_width: float = Field(0.2, ge=0, description="cost reduction per metre of gap width [1/m]")
    hysteresis_margin: float = Field(
        0.5, ge=0, description="the other side must be cheaper by this much to switch sides [cost units]"
    )
    hysteresis_memory: int = Field(
        10, ge=0, description="frames an obstacle may be missing (perception flicker) before the hysteresis "
        "policy forgets its side [-]"
    )
    tie_break: Literal["left", "right"] = Field(
        "left",
        description="side the ego passes on when both gaps cost the same (left: overtaking in right-hand traffic) [-]",
    )

    def scaled(self, k: float) -> Self:
        """A copy for a vehicle k times the size.

        Both cost terms are a weight [1/m] times a length, so every cost scales with k: the
        weights keep their balance unchanged and the hysteresis margin (in cost units) scales
        with k like the metre-valued gap margin.
        """
        return self.model_copy(
            update={"gap_margin": self.gap_margin * k, "hysteresis_margin": self.hysteresis_margin * k}
        )
