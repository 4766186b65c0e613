"""The reference path and the road of a converted planning problem (`common/commonroad/road.py`), on a map this
test writes with commonroad-io's own writer. Runs in the CommonRoad venv (`.ci/run`)."""

from __future__ import annotations

import numpy as np
from commonroad_helpers import write_corner_scenario, write_scenario

from common import commonroad
from common.frenet import ReferencePath
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner


def test_the_cruise_speed_is_the_routes_lowest_speed_limit_where_the_map_sets_one(tmp_path):
    # the ego starts at 8 m/s; a sign on its lane (the route) sets 14 m/s and one on the lane beside it 5 m/s: the
    # driver keeps to its own lane's limit, not to the start's speed nor to a limit the route does not take
    path = tmp_path / "ZAM_FcpLimit-1_1_T-1.xml"
    write_scenario(path, speed_limits={1: 14.0, 2: 5.0})
    sc = commonroad.convert(path).scenario
    assert (sc.ego.start.speed, sc.ego.cruise_speed) == (8.0, 14.0)
    # no sign on the route: the start's speed (the traffic's), as before
    write_scenario(path, speed_limits={2: 5.0})
    assert commonroad.convert(path).scenario.ego.cruise_speed == 8.0


def test_a_sharp_corner_of_the_lane_centre_is_rounded_and_the_road_stops_short_of_the_bends_centre(tmp_path):
    # a centre line that turns through 90° in one vertex (radius 0) as real maps' lanelets do where a lane
    # widens: followed as it is, the inside of the corner has no single (s, d), and the ego, seen beside a car
    # there in Frenet coordinates, drove into it (inD's DEU_AachenUniTemplergraben, tools/map_scenarios)
    xml = tmp_path / "ZAM_FcpCorner-1_1_T-1.xml"
    write_corner_scenario(xml)
    sc = commonroad.convert(xml).scenario
    ref = ReferencePath(sc.reference_path.waypoints)
    kappa = ref.curvature(np.arange(0.0, ref.length, 0.1))
    assert 1.0 / np.abs(kappa).max() > 0.6 * commonroad.MIN_RADIUS
    profile = sc.road.profile
    s, right, left = (np.asarray(v) for v in (profile.s, profile.right, profile.left))
    for d in (right, left):  # every point of the road's edge has one (s, d): mapped there and back, it stays
        back_s, back_d = ref.to_frenet(ref.to_cartesian(s, d))
        np.testing.assert_allclose(np.c_[back_s, back_d], np.c_[s, d], atol=1e-3)
    corner_s = float(ref.to_frenet(np.array([50.0, 0.0]))[0])
    at_corner = np.abs(s - corner_s) < 2.0
    assert (left[at_corner] < 0.9 / kappa.max()).all()  # the inside, held short of the centre (0.8 where sampled)
    assert (right[at_corner] < -3.4).all()  # the outside keeps the lane
    outcome = run_closed_loop(sc, Planner.for_scenario(sc))
    assert outcome.report.reached_goal and not outcome.report.collision
