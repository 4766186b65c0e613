"""Synthetic CommonRoad traffic scenarios (tools/traffic_scenarios.py); runs where the [commonroad] extra is
installed (.ci/run's .venv-commonroad)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("commonroad")

from common import commonroad
from tools import traffic_scenarios


def test_the_families_are_written_and_read_back_by_commonroad(tmp_path):
    assert traffic_scenarios.main([str(tmp_path), "--only", "late_P1"]) == 0
    (xml,) = tmp_path.glob("*.xml")
    assert xml.name == "ZAM_lateP1-1_1_T-1.xml"
    cr, problems = commonroad.read(xml)
    cars = sorted(cr.dynamic_obstacles, key=lambda o: o.initial_state.position[0])
    assert [float(o.initial_state.position[0]) for o in cars] == [0.0, 80.0]  # 20 m behind the ego, 60 m ahead
    (problem,) = problems.planning_problem_dict.values()
    window = problem.goal.state_list[0].time_step
    assert (window.start, window.end) == (120, 160)
    names = traffic_scenarios.families()
    assert len(names) == 71 and sum(n.startswith("cutin_") for n in names) == 36


def test_a_lane_change_is_smooth_and_ends_in_the_target_lane():
    y = traffic_scenarios.lane_change(0.5, 3.5, 3.5, 0.0)
    t = np.linspace(0.0, 6.0, 601)
    ys = np.array([y(tt) for tt in t])
    assert ys[0] == 3.5 and ys[-1] == 0.0 and np.all(np.diff(ys) <= 0.0)
    assert np.max(np.abs(np.diff(ys) / 0.01)) == pytest.approx(1.875 * 3.5 / 3.5, rel=1e-3)  # peak 1.875·Δy/T
