"""Tracker faults: on a path flagged FALLBACK the ego slows (never above a fraction of cruise) and comes
to rest on it, within its comfort braking distance; on a short fallback path it stops."""

from pathlib import Path

import numpy as np

from common.model import EgoState, PathStatus
from common.model import Path as LocalPath
from common.scenario import load_scenario
from services.tracker.config import TrackerConfig
from services.tracker.core import SpeedDecision, plan_speed

SCENARIO = load_scenario(Path(__file__).parents[3] / "scenarios" / "paper_comparative.json")
VEHICLE = SCENARIO.ego.vehicle
CONFIG = TrackerConfig.for_vehicle(VEHICLE)


def _straight(length: float, n: int = 100) -> LocalPath:
    s = np.linspace(0.0, length, n)
    z = np.zeros(n)
    return LocalPath(s=s, d=z, phi=z, u=z[:-1], x=s.copy(), y=z, yaw=z, kappa=z)


def _ego(speed: float) -> EgoState:
    return EgoState(x=0.0, y=0.0, yaw=0.0, speed=speed, steer=0.0, accel=0.0, stamp=0.0)


def test_a_fallback_path_caps_the_speed_and_rests_before_its_end():
    path, cruise = _straight(99.0), 6.0
    normal = plan_speed(path, PathStatus.OPTIMAL, _ego(6.0), 0.0, cruise, VEHICLE, config=CONFIG)
    fb = plan_speed(path, PathStatus.FALLBACK, _ego(6.0), 0.0, cruise, VEHICLE, config=CONFIG)
    assert normal.decision is SpeedDecision.CRUISE and normal.stop_s is None
    assert fb.decision is SpeedDecision.FALLBACK
    cap = CONFIG.fallback_speed_factor * cruise
    far = fb.s > 40.0  # after the comfort ramp down from 6 m/s
    assert np.all(fb.v[far] <= cap + 1e-9)
    assert fb.stop_s is not None and fb.stop_s <= path.s[-1] - CONFIG.stop_margin + 1e-6
    assert fb.v[-1] == 0.0
    assert fb.accel[0] < 0.0  # it slows down now


def test_a_short_fallback_path_makes_it_stop():
    fb = plan_speed(_straight(8.0, 20), PathStatus.FALLBACK, _ego(6.0), 0.0, 6.0, VEHICLE, config=CONFIG)
    assert fb.decision is SpeedDecision.FALLBACK
    assert fb.stop_s is not None and fb.stop_s <= 8.0
    assert fb.accel[0] <= -CONFIG.comfort_decel + 1e-9  # braking from the start
