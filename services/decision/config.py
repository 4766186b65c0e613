"""Configuration of the Decision Governor (DG), paper Sec. III-B."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import ConfigDict, Field, model_validator

from common.fields import VehicleScaled, non_negative, positive
from common.model import PolicyName


class DecisionConfig(VehicleScaled):
    """Decision-tree parameters (paper Fig. 3). Length defaults are for a full-size car."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: PolicyName = Field(
        "cost", description="what to do when both gaps fit: cheaper gap, risk term, or cheaper gap with memory [-]"
    )
    gap_margin: float = Field(
        0.4, ge=0, description="clearance a gap needs beyond the ego width to fit [m]; above the Boundary "
        "Generator's road_margin (0.2 m), so a gap beside the road edge that fits leaves a corridor at least "
        "0.2 m wide for the ego's yaw and tracking error"
    )
    w_deviation: float = non_negative(1.0,
        "cost per metre of lateral deviation of the ego's reference point from d=0 needed to use a gap", "1/m")
    w_width: float = non_negative(0.2, "cost reduction per metre of gap width", "1/m")
    hysteresis_margin: float = Field(
        0.5, ge=0, description="the other side must be cheaper by this much to switch sides [cost units]"
    )
    hysteresis_memory: int = non_negative(10,
        "frames an obstacle may be missing (perception flicker) before the hysteresis policy forgets its side", "-")
    kept_gap_margin: float = non_negative(0.3,
        "a side already taken stays while its gap is at least the ego width plus this (≤ gap_margin: hysteresis "
        "on 'fits', so noise on a marginal gap does not flip fits/blocked; above the Boundary Generator's "
        "road_margin, so a kept gap beside the road edge still leaves an open corridor)", "m")
    switch_margin: float = non_negative(0.5,
        "a side already taken is given up for the other only when the other gap is cheaper by this much (every "
        "policy)", "cost units")
    switch_curvature_fraction: float = Field(
        0.5, gt=0, le=1, description="share of the curvature limit tan(δmax)/(ℓf+ℓr) a side change may use "
        "when judging whether it is still drivable before the obstacle [-]"
    )
    switch_lateral_accel: float = positive(3.0,
        "lateral acceleration a side change may use at the ego's speed, κ ≤ a/v²", "m/s²")
    switch_confirm_time: float = non_negative(0.3,
        "a held side gives way (to the other side, or to BLOCKED) only once the change has been proposed this "
        "long, while the ego could still stop before the obstacle after waiting it out; one noisy frame, before "
        "the static smoother has settled, does not flip a side", "s")
    evasive_lateral_accel: float = positive(6.0,
        "a first decision with no side drivable at switch_lateral_accel, ahead of an obstacle the ego cannot stop"
        " short of at stop_decel, may take a side drivable at the lateral acceleration the stop would need "
        "(v²/(2·room)), up to this: a swerve no harsher than the stop; below tyre friction (about 9 m/s²)", "m/s²")
    follower_range: float = positive(60.0,
        "a car behind the ego in its lane up to this far (its front to the ego's rear) counts as following it "
        "(`evasive_lateral_accel`)", "m")
    stop_decel: float = positive(2.0,
        "a side already taken whose gap closes becomes BLOCKED (stop short) only while the ego can still stop "
        "before the obstacle at this deceleration, v²/(2a); later it keeps the side and squeezes through, the "
        "tracker's conflict check watching the true footprints", "m/s²")
    association_gate: float = positive(2.0,
        "an obstacle with a new id takes over the memory of a vanished one whose centre was this close (s, d)", "m")
    forget_after: float = non_negative(1.0, "an obstacle not seen for this long loses its remembered side", "s")
    tie_break: Literal["left", "right"] = Field(
        "left",
        description="side the ego passes on when both gaps cost the same (left: overtaking in right-hand traffic) [-]",
    )

    @model_validator(mode="after")
    def _kept_margin_below_gap_margin(self) -> Self:
        if self.kept_gap_margin > self.gap_margin:
            raise ValueError("kept_gap_margin must not exceed gap_margin (a kept gap needs less, not more)")
        return self

    def scaled(self, k: float) -> Self:
        """A copy for a vehicle k times the size.

        Both cost terms are a weight [1/m] times a length, so every cost scales with k: the
        weights keep their balance unchanged and the margins (in cost units) scale with k like
        the metre-valued ones. Time stays unscaled, so a lateral acceleration scales with k.
        """
        scaled = ("gap_margin", "kept_gap_margin", "hysteresis_margin", "switch_margin", "switch_lateral_accel",
                  "evasive_lateral_accel", "follower_range", "stop_decel", "association_gate")
        return self.model_copy(update={name: getattr(self, name) * k for name in scaled})
