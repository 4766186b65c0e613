"""bench/rests.py: a drive that stood, in a path outage, where a passing car's band covers it — and one that did not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.rests import band_rest
from common.frenet import ReferencePath
from common.metrics import RunReport
from common.scenario import Obstacle, load_scenario
from composition.closed_loop import PathOutage, SimOutcome

ROOT = Path(__file__).resolve().parents[2]


def standing(scenario, s: float, d: float, t_end: float = 12.0) -> SimOutcome:
    """An outcome whose ego stands at (s, d) from t = 0 to t_end [s] (50 Hz samples), no cycles kept."""
    t = np.arange(0.0, t_end, 0.02)
    ref = ReferencePath(scenario.reference_path.waypoints)
    x, y = ref.to_cartesian(s, d)
    states = np.c_[t, np.full_like(t, x), np.full_like(t, y), np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)]
    return SimOutcome(report=RunReport.model_construct(), states=states)


@pytest.fixture(scope="module")
def oncoming_road():
    base = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    car = Obstacle.model_validate({"id": "onc", "kind": "vehicle", "frenet": {"s": 70.0, "d": 3.5, "heading": 3.14159},
                                   "length": 4.6, "width": 1.9, "motion": {"type": "follow_lane", "speed": 8.0}})
    return base.model_copy(update={"obstacles": [car], "randomize": None})


def test_standing_on_the_passing_line_is_a_rest_in_its_band(oncoming_road):
    rest = band_rest(oncoming_road, 1, PathOutage(start=1.0, duration=10.0), standing(oncoming_road, 30.0, 2.4))
    assert rest.in_band and rest.car == "onc"
    assert rest.way_out is None and not rest.avoidable  # no cycle to tell whether a way out was in reach


def test_standing_in_the_own_lane_is_not(oncoming_road):
    rest = band_rest(oncoming_road, 1, PathOutage(start=1.0, duration=10.0), standing(oncoming_road, 30.0, 0.0))
    assert not rest.in_band


def test_only_the_outage_counts(oncoming_road):
    # the car passes s = 30 at t ≈ 5 s; an outage over by then leaves the rest on the line uncounted
    rest = band_rest(oncoming_road, 1, PathOutage(start=0.5, duration=2.0), standing(oncoming_road, 30.0, 2.4))
    assert not rest.in_band
