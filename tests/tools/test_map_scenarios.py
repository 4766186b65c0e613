"""CommonRoad traffic scenarios on a given map (tools/map_scenarios.py); runs where the [commonroad] extra is
installed (.ci/run's .venv-commonroad)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("commonroad")

from common import commonroad
from tools import map_scenarios


def _lanelet(lid: int, start: tuple[float, float], end: tuple[float, float], successor: list[int]):
    from commonroad.scenario.lanelet import Lanelet

    a, b = np.array(start), np.array(end)
    u = (b - a) / np.linalg.norm(b - a)
    left = np.array([-u[1], u[0]]) * 1.75
    centre = np.linspace(a, b, 11)
    return Lanelet(left_vertices=centre + left, center_vertices=centre, right_vertices=centre - left,
                   lanelet_id=lid, successor=successor)


@pytest.fixture
def crossroads(tmp_path):
    """A map of two roads crossing at (100, 0): west to east (lanelets 1, 2) and south to north (3, 4)."""
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.lanelet import LaneletNetwork
    from commonroad.scenario.scenario import Scenario, ScenarioID

    cr = Scenario(dt=0.1, scenario_id=ScenarioID(country_id="DEU", map_name="Cross", map_id=1))
    net = LaneletNetwork()
    for lanelet in (_lanelet(1, (0, 0), (80, 0), [2]), _lanelet(2, (80, 0), (160, 0), []),
                    _lanelet(3, (100, -80), (100, -20), [4]), _lanelet(4, (100, -20), (100, 60), [])):
        net.add_lanelet(lanelet)
    cr.add_objects(net)
    path = tmp_path / "DEU_Cross-1.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        CommonRoadFileWriter(cr, PlanningProblemSet([]), author="test", affiliation="", source="test",
                             tags=set()).write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return path


def test_a_route_follows_successors_and_the_crossing_is_found(crossroads):
    cr, _ = commonroad.read(crossroads)
    found = {r.lanelets: r for r in map_scenarios.routes(cr.lanelet_network)}
    assert set(found) == {(1, 2), (3, 4), (2,), (4,)}  # every route of at least 60 m
    assert found[(1, 2)].arc[-1] == pytest.approx(160.0)
    assert map_scenarios.crossing(found[(1, 2)], found[(3, 4)]) == pytest.approx((100.0, 80.0))
    assert map_scenarios.crossing(found[(1, 2)], found[(2,)]) is None  # collinear: no crossing point


def test_the_scenarios_of_a_map_convert_and_time_the_crossing_car(crossroads, tmp_path):
    out = tmp_path / "out"
    assert map_scenarios.main([str(out), str(crossroads), "--routes", "1", "--speed", "10"]) == 0
    names = sorted(p.name for p in out.glob("*.xml"))
    assert names == ["DEU_Cross1R0cross-1_1_T-1.xml", "DEU_Cross1R0lead-1_1_T-1.xml", "DEU_Cross1R0parked-1_1_T-1.xml"]
    cr, problems = commonroad.read(out / names[0])
    (problem,) = problems.planning_problem_dict.values()
    assert problem.initial_state.position == pytest.approx([5.0, 0.0]) and problem.initial_state.velocity == 10.0
    (car,) = cr.dynamic_obstacles
    at = car.prediction.trajectory.state_at_time_step(95)  # the ego, at 10 m/s from x = 5, would reach x = 100 at 9.5 s
    assert at.position == pytest.approx([100.0, 0.0], abs=0.01)  # and so does the car, 80 m up its road
    parked, _ = commonroad.read(out / names[2])
    (still,) = parked.static_obstacles
    assert still.initial_state.position == pytest.approx([45.0, -0.9])  # 0.9 m right of the lane centre
    for name in names:  # each one is a scenario fcp drives
        conversion = commonroad.convert(out / name)
        assert conversion.scenario.goal.s > conversion.scenario.ego.start.s + 100.0


def test_a_route_whose_successor_runs_back_is_not_driven():
    # some maps chain a lanelet to one that starts where it ends but runs back (SinD's CHN_CHANGCHUN): a car
    # along that chain reversed on the spot into the ego behind it
    from commonroad.scenario.lanelet import LaneletNetwork

    net = LaneletNetwork()
    net.add_lanelet(_lanelet(1, (0, 0), (80, 0), [5]))
    net.add_lanelet(_lanelet(5, (80, 0), (0, 3.5), []))
    net.add_lanelet(_lanelet(6, (0, 10), (80, 10), [7]))
    net.add_lanelet(_lanelet(7, (80, 10), (80, 90), []))  # a right angle: a sharp turn, not a fold
    assert {r.lanelets for r in map_scenarios.routes(net)} == {(5,), (6, 7), (7,)}  # none from 1: (1, 5) folds
