"""Recorder configuration: MCAP chunking and flush cadence, and the look of the Foxglove scene."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field


class RecorderConfig(BaseModel):
    """How the recorder writes its MCAP file. Length defaults are for a full-size car (4.5 m)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    compression: Literal["zstd", "lz4", "none"] = Field("zstd", description="chunk compression [-]")
    chunk_size: int = Field(
        4 * 1024 * 1024, ge=1024,
        description="a chunk is closed when it grows past this, or at the flush period, whichever is first [bytes]",
    )
    flush_period: float = Field(
        0.5, gt=0, le=1.0,
        description="longest time a message waits in memory before its chunk is written and flushed, "
        "so a killed recorder loses at most about this much (plus one period of scheduling) [s]",
    )
    queue: int = Field(
        20_000, ge=100,
        description="received messages the recorder may hold before it writes them; beyond, the oldest "
        "are dropped and counted (at 50 Hz cycles the pipeline makes ~500 messages/s) [-]",
    )
    scene: bool = Field(True, description="also write the Foxglove scene channels (SceneUpdate, FrameTransform; "
                        "protobuf) for viewers [-]")
    telemetry: bool = Field(True, description="also write one telemetry message per planning cycle (json) [-]")
    line_width: float = Field(0.12, gt=0, description="thickness of scene line strips [m]")
    ego_height: float = Field(1.5, gt=0, description="height of the ego's scene cube [m]")
    trajectory_segment: int = Field(
        25, ge=1,
        description="vehicle states between two updates of the driven-trajectory line strip, which is "
        "re-sent whole so a seek shows all of it [-]",
    )
    trajectory_spacing: float = Field(
        0.25, gt=0, description="least distance between two kept points of the driven trajectory [m]")

    def scaled(self, k: float) -> Self:
        """A copy with every length multiplied by k (k = 0.1 for the 1/10-scale MuSHR car)."""
        return self.model_copy(update={"line_width": self.line_width * k, "ego_height": self.ego_height * k,
                                       "trajectory_spacing": self.trajectory_spacing * k})
