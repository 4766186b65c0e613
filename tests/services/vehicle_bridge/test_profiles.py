"""The named vehicle profiles (`services/vehicle_bridge/profiles.py`): MuSHR's is the track scenario's vehicle, and
its bridge config scales only what depends on the car's size."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.scenario import load_scenario
from services.vehicle_bridge.config import MushrConfig
from services.vehicle_bridge.profiles import MUSHR, profile

ROOT = Path(__file__).resolve().parents[3]


# -- profile and config ------------------------------------------------------------------------------
def test_mushr_profile_matches_the_track_scenario():
    veh = MUSHR.vehicle
    assert profile("mushr") is MUSHR
    assert 0.29 <= veh.wheelbase <= 0.33 and veh.max_steer == 0.34 and MUSHR.cruise_speed <= 1.0
    sc = load_scenario(ROOT / "scenarios" / "mushr_track.json")
    assert sc.ego.vehicle == veh and sc.ego.cruise_speed == MUSHR.cruise_speed
    assert all((o.length, o.width) == (veh.length, veh.width) for o in sc.obstacles if o.kind == "vehicle")
    with pytest.raises(KeyError):
        profile("f1tenth")


def test_mushr_config_scales_only_its_speed_threshold():
    c = MushrConfig()
    s = c.scaled(0.1)
    assert s.static_speed == pytest.approx(0.1 * c.static_speed)
    assert s.model_dump(exclude={"static_speed"}) == c.model_dump(exclude={"static_speed"})
