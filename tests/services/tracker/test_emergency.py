"""The physical envelope beside the normal one (`Vehicle.physical_decel`): a stop that max_decel cannot make short of
its line is braked up to the car's physical limit, flagged on the profile and the command; every other stop is the
normal envelope's, unchanged."""

import math
import os
import sys
from dataclasses import replace

import numpy as np
import pytest

from common.model import PathStatus
from common.scenario import Vehicle
from services.tracker.control import Controller
from services.tracker.core import SpeedDecision, plan_speed
from services.tracker.cycle import EMERGENCY, TrackerCycle

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tracker_helpers import CFG, ego_at, parked, straight

NORMAL = Vehicle(max_speed=30.0, max_accel=2.5, max_decel=8.0)  # a converted CommonRoad car's normal envelope
PHYSICAL = NORMAL.model_copy(update={"physical_decel": 11.5})  # … and its type's a_max beside it


def _stop_for(vehicle: Vehicle, car_s: float, speed: float = 20.0):
    return plan_speed(straight(), PathStatus.OPTIMAL, ego_at(speed), 0.0, speed, vehicle, None, (), CFG,
                      static=[parked("car", s=car_s, d=0.0)])


def test_a_stop_max_decel_cannot_make_is_braked_within_the_physical_limit_and_flagged():
    # the parked car 30 m ahead: its stop line 24 m ahead asks 20²/(2·24) ≈ 8.3 m/s², beyond max_decel
    normal, physical = _stop_for(NORMAL, 30.0), _stop_for(PHYSICAL, 30.0)
    assert normal.decision is physical.decision is SpeedDecision.OBSTRUCTED
    # the first knot (1 m apart) where the ego's footprint, grown by static_margin, touches the car, less stop_margin
    line = math.ceil(30.0 - 2.5 - 0.5 * NORMAL.length - CFG.static_margin) - CFG.stop_margin
    # the normal envelope overruns the line (its earliest rest at 8 m/s², 25 m on): a touch the margin may not absorb
    assert not normal.emergency and normal.stop_s is not None and normal.stop_s > line
    assert float(np.min(normal.accel)) >= -NORMAL.max_decel - 1e-9
    # the physical envelope rests the ego at the line, braking beyond max_decel and within 11.5 m/s²
    assert physical.emergency and physical.stop_s is not None and physical.stop_s <= line + 1e-9
    assert -11.5 - 1e-9 <= float(np.min(physical.accel)) < -NORMAL.max_decel


@pytest.mark.parametrize("car_s", [45.0, 80.0])  # a stop at max_decel's edge (≈ 7.4 m/s²), one in comfort
def test_a_stop_the_normal_envelope_makes_is_unchanged_by_the_physical_limit(car_s):
    normal, physical = _stop_for(NORMAL, car_s), _stop_for(PHYSICAL, car_s)
    assert not normal.emergency and not physical.emergency
    assert physical.stop_s == normal.stop_s
    np.testing.assert_array_equal(physical.v, normal.v)
    np.testing.assert_array_equal(physical.accel, normal.accel)


def test_the_controller_brakes_beyond_max_decel_only_on_an_emergency_profile():
    ego = replace(ego_at(20.0), accel=-NORMAL.max_decel)  # braking hard already
    physical = Controller(PHYSICAL, CFG).step(ego, straight(), _stop_for(PHYSICAL, 30.0), 0.02)
    normal = Controller(NORMAL, CFG).step(ego, straight(), _stop_for(NORMAL, 30.0), 0.02)
    assert -11.5 - 1e-9 <= physical.accel < -NORMAL.max_decel
    assert normal.accel >= -NORMAL.max_decel - 1e-9
    # a car with a physical limit, on a profile the normal envelope makes: no braking beyond max_decel
    calm = Controller(PHYSICAL, CFG).step(ego, straight(), _stop_for(PHYSICAL, 45.0), 0.02)
    assert calm.accel >= -NORMAL.max_decel - 1e-9


@pytest.mark.parametrize(("car_s", "flagged"), [(30.0, True), (45.0, False)])
def test_the_command_of_an_emergency_stop_says_so_in_its_reason(car_s, flagged):
    cycle = TrackerCycle()
    cycle.configure(PHYSICAL, CFG)
    cycle.on_path(straight(), 0.0)
    cycle.plan(PathStatus.OPTIMAL, None, ego_at(20.0), 20.0, (), [parked("car", s=car_s, d=0.0)])
    cmd = cycle.command(ego_at(20.0), 0.0, 0.02)
    assert (EMERGENCY in cmd.reason) is flagged
    assert cmd.reason.startswith(SpeedDecision.OBSTRUCTED.value)
