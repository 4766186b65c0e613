"""Bounds faults: a road blocked wall to wall gives a corridor closed from the wall on, whatever
the partition, and the optimizer then still returns a finite path, slacked or flagged fallback."""

from pathlib import Path

import numpy as np
import pytest

from common.model import EgoState, ObjectKind, PathStatus, PerceivedObject
from common.scenario import load_scenario
from composition.pipeline import Planner

SCENARIO = load_scenario(Path(__file__).parents[3] / "scenarios" / "paper_comparative.json")


def _wall(s: float, n: int = 4) -> list[PerceivedObject]:
    """Parked cars side by side across the whole road (d −2.5 … 5.25) at s."""
    return [PerceivedObject(id=f"wall{i}", kind=ObjectKind.VEHICLE, x=s, y=-2.0 + 2.2 * i, yaw=np.pi / 2,
                            speed=0.0, length=2.2, width=1.8) for i in range(n)]


@pytest.mark.parametrize("policy", ["cost", "risk", "hysteresis"])
def test_a_wall_across_the_road_closes_the_corridor_and_the_path_stays_finite(policy):
    planner = Planner.for_scenario(SCENARIO, policy=policy)
    ego = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0)
    out = planner.step(_wall(30.0), ego)
    c = out.corridor
    assert c.first_blocked_s is not None and 20.0 <= c.first_blocked_s <= 30.0  # before the wall's near edge
    assert c.blocked[(c.s >= 28.0) & (c.s <= 31.0)].all()  # the wall's knots
    assert not c.blocked[: np.searchsorted(c.s, 15.0)].any()  # open up to the wall
    r = out.result
    assert r.status in (PathStatus.BLOCKED, PathStatus.FALLBACK)  # never OPTIMAL through the wall
    assert r.stop_s == c.first_blocked_s
    for a in (r.path.s, r.path.d, r.path.x, r.path.y, r.path.yaw, r.path.kappa):
        assert np.all(np.isfinite(a))
    assert np.all(r.path.d >= SCENARIO.road.right_limit - 0.5) and np.all(r.path.d <= SCENARIO.road.left_limit + 0.5)


def test_inverted_bounds_everywhere_are_blocked_not_an_exception():
    planner = Planner.for_scenario(SCENARIO)
    ego = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0)
    out = planner.step(_wall(1.0, n=5), ego)  # the wall right at the ego: nothing fits from the first knots
    assert out.corridor.first_blocked_s is not None and out.corridor.first_blocked_s <= 5.0
    assert np.all(np.isfinite(out.result.path.d))
