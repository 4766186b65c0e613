"""Configuration of the Data Processor (DP), paper Sec. III-A."""

from __future__ import annotations

from typing import Self

from pydantic import ConfigDict, Field

from common.fields import VehicleScaled, non_negative, positive

# Fields in these units scale with the car: the scenarios keep time unscaled, so speeds shrink
# with lengths (the 1/10-scale MuSHR car cruises at 0.8 m/s, the full-size one at 8 m/s).
_SCALED_UNITS = ("[m]", "[m/s]")


class PerceptionConfig(VehicleScaled):
    """Safety buffers, clustering, prediction and range of the DP. Length defaults are for a full-size car."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ds: float = positive(1.0, "knot spacing Δs", "m")
    horizon: int = Field(100, gt=1, description="number of knots N")
    longitudinal_buffer: float = non_negative(0.75,
        "added to each end of a vehicle box; the Boundary Generator adds the ego half-length along s on top, so "
        "the corridor holds for the whole ego footprint", "m")
    lateral_buffer: float = non_negative(0.5, "added to each side of a vehicle box", "m")
    pedestrian_buffer: float = non_negative(0.5, "added to every side of a pedestrian box", "m")
    edge_spacing: float = positive(0.5, "spacing of the edge points interpolated in Frenet", "m")
    vertex_spacing: float = positive(3.0,
        "longest piece of a box edge between exactly projected vertices; on a curve of curvature κ the Frenet "
        "image of a straight piece of length ℓ bows ≈ ℓ²κ/8 off its chord", "m")
    dbscan_eps: float = positive(1.5, "DBSCAN neighbourhood radius ε in (s, d)", "m")
    dbscan_min_samples: int = Field(2, ge=1, description="DBSCAN core-point count, the point itself included")
    static_speed_threshold: float = non_negative(0.5, "objects slower than this are static", "m/s")
    static_window: int = Field(
        50, ge=1, description="a static object's pose is averaged over at most this many frames (1: off) [-]"
    )
    static_gate: float = positive(1.5,
        "a static object's measurement farther than this from its track restarts it; a new id takes over a "
        "vanished track this close", "m")
    static_forget: float = non_negative(1.0, "a static track not seen for this long is dropped", "s")
    prediction_horizon: float = non_negative(10.0, "constant-velocity prediction horizon", "s")
    prediction_dt: float = positive(0.1, "prediction time step", "s")
    lane_alignment_tolerance: float = non_negative(0.15,
        "a vehicle within this of the lane direction (either way) follows its lane: one frame's heading says too "
        "little of its lateral speed, which is measured over frames instead (lateral_window)", "rad")
    lateral_window: float = positive(1.0,
        "a lane-following vehicle's lateral speed ḋ is measured as the least-squares slope of its d over the "
        "frames of this long a window, not from one frame's heading", "s")
    lateral_speed_threshold: float = non_negative(0.5,
        "a lane-following vehicle whose measured ḋ is below this is predicted at constant d (position noise σ = "
        "0.1 m gives σ ≈ 0.11 m/s on ḋ over a 1 s window at 10 Hz)", "m/s")
    lane_change_width: float = non_negative(3.5,
        "a lane-following vehicle that moves sideways is predicted to stop after this much lateral travel (one "
        "lane change), not to carry on across the road", "m")
    rear_range: float = non_negative(10.0, "obstacles entirely more than this behind the ego's s are dropped", "m")
    rear_closing_time: float = non_negative(5.0,
        "one faster than the ego coming from behind is kept as long as it would close in to rear_range within "
        "this; a car in the next lane must be seen before the ego moves over", "s")
    max_obstacles: int = Field(
        64, ge=1, description="keep at most this many obstacles, nearest to the ego first (bounds cycle time)"
    )

    def scaled(self, k: float) -> Self:
        """A copy with every length and speed multiplied by k (k = 0.1 for the 1/10-scale MuSHR car).

        Counts and times are kept: N knots of k·Δs, the same prediction horizon in seconds.
        """
        if k <= 0:
            raise ValueError(f"scale factor must be positive, got {k}")
        scaled = [n for n, f in type(self).model_fields.items() if (f.description or "").endswith(_SCALED_UNITS)]
        return self.model_copy(update={n: getattr(self, n) * k for n in scaled})
