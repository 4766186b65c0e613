"""Decision faults: an obstacle whose two gaps cost about the same, read with perception noise and
missing from some frames (flicker): `cost` may flip sides from frame to frame, `hysteresis` keeps its side."""

from pathlib import Path

import numpy as np

from common.frenet import ReferencePath
from common.model import EgoState, ObjectKind, PerceivedObject, RoadLimits, Side
from common.scenario import load_scenario
from composition.pipeline import PlannerConfig
from services.decision.core import make_policy
from services.perception_proc import core as perception

SCENARIO = load_scenario(Path(__file__).parents[3] / "scenarios" / "paper_comparative.json")
CONFIG = PlannerConfig.for_vehicle(SCENARIO.ego.vehicle)
REF = ReferencePath(SCENARIO.reference_path.waypoints)
ROAD = RoadLimits(right=-6.0, left=6.0)  # wide: both gaps beside a car in the middle fit
EGO = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0, steer=0.0, accel=0.0, stamp=0.0)
SHAPE = SCENARIO.ego.vehicle


def _scene(d: float, yaw: float = 0.0):
    car = PerceivedObject(id="parked", kind=ObjectKind.VEHICLE, x=30.0, y=d, yaw=yaw, speed=0.0, length=4.5, width=1.8)
    return perception.process([car], EGO, REF, ROAD, CONFIG.perception)


def _side(policy, scene) -> Side | None:
    p = policy.partition(scene, SHAPE)
    return Side.LOWER if "parked" in p.lower else Side.UPPER if "parked" in p.upper else None


def _tie() -> float:
    """The d at which `cost` switches the parked car's side (bisection)."""
    lo, hi = -1.5, 1.5
    policy = make_policy(CONFIG.decision, "cost")
    s_lo = _side(policy, _scene(lo))
    assert s_lo is not None and _side(policy, _scene(hi)) not in (None, s_lo), "no side switch to straddle"
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _side(policy, _scene(mid)) == s_lo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _noisy_frames(n: int, seed: int):
    tie = _tie()
    rng = np.random.default_rng(seed)
    for _ in range(n):
        if rng.random() < 0.2:  # flicker: the car is missing from this frame
            yield perception.process([], EGO, REF, ROAD, CONFIG.perception)
        else:
            yield _scene(tie + rng.normal(0.0, 0.05), yaw=rng.normal(0.0, 0.02))


def test_cost_flips_at_the_tie_under_noise():
    policy = make_policy(CONFIG.decision, "cost")
    sides = {_side(policy, sc) for sc in _noisy_frames(60, seed=3)} - {None}
    assert sides == {Side.LOWER, Side.UPPER}  # the precondition that makes the next test meaningful


def test_hysteresis_keeps_its_side_under_noise_and_flicker():
    for seed in range(3):
        policy = make_policy(CONFIG.decision, "hysteresis")
        sides = [_side(policy, sc) for sc in _noisy_frames(60, seed=seed)]
        assert len(set(sides) - {None}) == 1, sides
