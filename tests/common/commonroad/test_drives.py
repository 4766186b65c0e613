"""FCP's drives on small CommonRoad maps this test writes with commonroad-io's own writer (converted by
`common/commonroad/`): traffic merging in, cutting in, a goal window with a car following, a parked car with a
faster car coming up the next lane. Runs in the CommonRoad venv (`.ci/run`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from commonroad_helpers import write_cut_in_scenario, write_late_window_scenario, write_merge_scenario

from common import commonroad
from composition.closed_loop import SimOutcome, run_closed_loop
from composition.pipeline import Planner


def drive(xml: Path, write: Callable[[Path], None]) -> SimOutcome:
    """The closed loop on the CommonRoad file `write` puts at `xml`, converted."""
    write(xml)
    sc = commonroad.convert(xml).scenario
    return run_closed_loop(sc, Planner.for_scenario(sc))


def test_a_car_merging_in_behind_and_a_lead_car_at_the_ego_speed_leave_the_ego_at_its_speed(tmp_path):
    # neither is met on the way (the lead car stays 60 m ahead, the merger behind): no swerve, no slowing,
    # so the merger that does not react to the ego never runs into it
    outcome = drive(tmp_path / "ZAM_FcpMerge-1_1_T-1.xml", write_merge_scenario)
    assert not outcome.report.collision and outcome.report.reached_goal
    speed, y = outcome.states[:, 4], outcome.states[:, 2]
    assert speed.min() > 24.0 and np.abs(y).max() < 0.3, (speed.min(), np.abs(y).max())


def test_a_car_cutting_in_ahead_is_braked_for_in_time_and_then_followed(tmp_path):
    # its heading stays within the lane-alignment tolerance: the lateral speed measured over frames shows
    # the lane change (before, the ego saw it only once the car was in its lane, and it collided); once in
    # the lane the car is followed, not stopped behind (before, the yield held turned into a stop to rest)
    outcome = drive(tmp_path / "ZAM_FcpCutIn-1_1_T-1.xml", write_cut_in_scenario)
    assert not outcome.report.collision and outcome.report.reached_goal
    speed = outcome.states[:, 4]
    assert speed.min() > 10.0, speed.min()


def test_a_goal_window_does_not_slow_the_ego_below_the_speed_of_a_car_following_it(tmp_path):
    # the pace of a late window (12-16 s, 6 s after cruising would arrive) would slow the ego to about 15 m/s;
    # the car 20 m behind at 25 m/s does not brake (recorded traffic): once it closes in, the ego keeps its speed
    outcome = drive(tmp_path / "ZAM_FcpLate-1_1_T-1.xml", write_late_window_scenario)
    assert not outcome.report.collision
    assert outcome.states[:, 4].min() > 20.0, outcome.states[:, 4].min()


@pytest.mark.parametrize("seed", [0, 1])
def test_a_parked_car_with_a_faster_car_coming_up_the_next_lane_is_not_swerved_into_it_under_noise(tmp_path, seed):
    # the ego at 20 m/s, a parked car 40 m ahead in its lane, a car at 26 m/s 34 m behind in the next lane
    # (tools/traffic_scenarios' stalled_S60_34_26), perception noise σ 0.1 m / 0.02 rad: the yield to that car
    # comes too late to stop before the swerve round the parked car enters its lane; before, the ego braked
    # along the swerve into the car's side in both seeds, now it brakes in its lane (`plan_speed`, keep-out)
    from tools import traffic_scenarios

    xml = tmp_path / "ZAM_stalledS603426-1_1_T-1.xml"
    traffic_scenarios.write(xml, "stalledS603426", traffic_scenarios.families()["stalled_S60_34_26"])
    sc = commonroad.convert(xml).scenario
    noise = {"position_noise_std": 0.1, "heading_noise_std": 0.02}
    sc = sc.model_copy(update={"perception": sc.perception.model_copy(update=noise)})
    outcome = run_closed_loop(sc, Planner.for_scenario(sc), seed=seed)
    assert not outcome.report.collision
