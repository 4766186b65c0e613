"""Configuration of the four FCP stages in one model: what the in-process pipeline, the stage nodes
and the benchmarks read. Only the stages' config models are imported (pydantic, no solver), so a
node that needs this does not load CasADi."""

from __future__ import annotations

from typing import Self

from pydantic import BaseModel, ConfigDict, Field

from common.scenario import Vehicle
from services.bounds.config import BoundsConfig
from services.decision.config import DecisionConfig
from services.optimizer.config import OptimizerConfig
from services.perception_proc.config import PerceptionConfig


class PlannerConfig(BaseModel):
    """Configuration of the four FCP stages (each stage's own model, defaults in one place)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig, description="Data Processor")
    decision: DecisionConfig = Field(default_factory=DecisionConfig, description="Decision Governor")
    bounds: BoundsConfig = Field(default_factory=BoundsConfig, description="Boundary Generator")
    optimizer: OptimizerConfig = Field(default_factory=OptimizerConfig, description="Path Optimizer")

    def scaled(self, k: float) -> Self:
        """Every length scaled by k (a 1/10-scale car: k ≈ 0.1)."""
        return self.model_copy(update={
            "perception": self.perception.scaled(k), "decision": self.decision.scaled(k),
            "bounds": self.bounds.scaled(k), "optimizer": self.optimizer.scaled(k),
        })

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle, **overrides: object) -> Self:
        """Defaults scaled to the vehicle's size (its length against a 4.5 m car)."""
        base = cls.model_validate(overrides) if overrides else cls()
        return base if vehicle.scale == 1.0 else base.scaled(vehicle.scale)
