"""Baseline planners (A*, RRT*, B-RRT*): collision-free paths on simple corridors, small budgets."""

import numpy as np
import pytest

from bench.baselines import PLANNERS, UnknownPlannerError, make_planner
from bench.baselines.astar import AStarPlanner
from bench.baselines.birrtstar import BiRRTStarPlanner
from bench.baselines.common import BaselineConfig, deviation_integral, edge_cost, inside_polygon
from bench.baselines.rrtstar import RRTStarConfig, RRTStarPlanner
from common.geometry import box_corners, convex_overlap
from common.model import EgoState, ObjectKind, PathStatus, PerceivedObject
from common.scenario import parse_scenario

BASELINES = ("astar", "rrtstar", "birrtstar")


def _scenario(obstacles: list[dict], left: float = 5.25) -> object:
    return parse_scenario({
        "format": "fcp-scenario/1", "name": "corridor", "reference_path": {"waypoints": [[0, 0], [200, 0]]},
        "road": {"right_limit": -2.5, "left_limit": left},
        "ego": {"start": {"s": 0, "d": 0, "speed": 5.0}}, "obstacles": obstacles, "goal": {"s": 150},
    })


def _planner(name: str, scenario, seed: int = 3):
    if name == "astar":
        return AStarPlanner.for_scenario(scenario)
    cls = RRTStarPlanner if name == "rrtstar" else BiRRTStarPlanner
    return cls.for_scenario(scenario, RRTStarConfig(), seed=seed)  # the planners' own sample budget


def _car(oid: str, x: float, y: float) -> PerceivedObject:
    return PerceivedObject(oid, ObjectKind.VEHICLE, x, y, 0.0, 0.0, 5.0, 2.0)


EGO = EgoState(x=0.0, y=0.0, yaw=0.0, speed=5.0)
PARKED = [_car("p1", 25.0, -1.2), _car("p2", 60.0, 2.8)]  # right lane, then left lane: a slalom


def _footprint_clear(path, objects, length=4.5, width=1.8) -> bool:
    """The ego box aligned with the (straight) reference, every 0.1 m along the path, clear of every
    true obstacle box: the collision model the baselines share with FCP's corridor (the safety
    buffers, not the model, cover the ego's own heading)."""
    obs = [box_corners(o.x, o.y, o.yaw, o.length, o.width) for o in objects]
    s = np.arange(path.s[0], path.s[-1], 0.1)
    d = np.interp(s, path.s, path.d)
    return not any(convex_overlap(box_corners(x, y, 0.0, length, width), b) for x, y in zip(s, d) for b in obs)


@pytest.mark.parametrize("name", BASELINES)
def test_collision_free_path_through_a_slalom(name):
    sc = _scenario([])
    cycle = _planner(name, sc).step(PARKED, EGO)
    path = cycle.result.path
    assert cycle.result.status == PathStatus.OPTIMAL, cycle.result.message
    assert np.all(np.diff(path.s) > 0)
    assert path.s[0] == pytest.approx(0.0, abs=1e-6) and path.s[-1] == pytest.approx(99.0)
    assert path.d[0] == pytest.approx(0.0, abs=1e-6)
    assert _footprint_clear(path, PARKED)
    # passes p1 on its left and p2 on its right, inside the road for the whole footprint
    assert np.interp(25.0, path.s, path.d) > -1.2 + 1.0 + 0.9
    assert np.interp(60.0, path.s, path.d) < 2.8 - 1.0 - 0.9
    assert np.all(path.d >= -2.5 + 0.9 - 1e-9) and np.all(path.d <= 5.25 - 0.9 + 1e-9)
    assert set(cycle.partition.lower) == {"p1"} and set(cycle.partition.upper) == {"p2"}
    assert np.all(np.isfinite(path.x)) and np.all(np.isfinite(path.kappa)) and len(path.u) == len(path.s) - 1


@pytest.mark.parametrize("name", BASELINES)
def test_path_returns_to_the_reference_on_an_empty_road(name):
    sc = _scenario([])
    ego = EgoState(x=0.0, y=1.5, yaw=0.0, speed=5.0)
    path = _planner(name, sc).step([], ego).result.path
    assert path.d[0] == pytest.approx(1.5, abs=1e-6)
    assert abs(path.d[-1]) < 0.5
    # the heading limit: no segment steeper than 45°
    assert np.all(np.abs(np.diff(path.d) / np.diff(path.s)) <= 1.0 + 1e-9)


@pytest.mark.parametrize("name", BASELINES)
def test_a_blocked_road_gives_a_fallback_that_stops_before_the_block(name):
    # a car across the whole road at s = 40: no way past
    sc = _scenario([], left=2.5)
    wall = [PerceivedObject("w", ObjectKind.VEHICLE, 40.0, 0.0, 0.0, 0.0, 2.0, 8.0)]
    cycle = _planner(name, sc).step(wall, EGO)
    assert cycle.result.status == PathStatus.FALLBACK
    first = cycle.corridor.first_blocked_s
    assert first is not None and first < 40.0 - 1.0 - 2.25 + 1.0
    assert cycle.result.path.s[-1] < 40.0 - 1.0 - 2.25 + 1e-6
    assert _footprint_clear(cycle.result.path, wall)


@pytest.mark.parametrize("name", ("rrtstar", "birrtstar"))
def test_sampling_planners_repeat_for_a_seed(name):
    sc = _scenario([])
    a = _planner(name, sc, seed=7).step(PARKED, EGO).result.path
    b = _planner(name, sc, seed=7).step(PARKED, EGO).result.path
    c = _planner(name, sc, seed=8).step(PARKED, EGO).result.path
    assert np.array_equal(a.d, b.d)
    assert not (len(a.d) == len(c.d) and np.array_equal(a.d, c.d))


def test_registry_builds_every_planner_and_rejects_unknown_names():
    sc = _scenario([])
    for name in PLANNERS:
        assert make_planner(name, sc, seed=0).name == name
    with pytest.raises(UnknownPlannerError):
        make_planner("dijkstra", sc)


def test_config_scales_lengths_and_keeps_angles():
    cfg = RRTStarConfig()
    small = cfg.scaled(0.1)
    assert small.step == pytest.approx(0.1 * cfg.step) and small.cell_d == pytest.approx(0.1 * cfg.cell_d)
    assert small.max_heading == cfg.max_heading and small.iterations == cfg.iterations
    assert small.deviation_weight == pytest.approx(10 * cfg.deviation_weight)
    assert BaselineConfig().scaled(2.0).cell_s == pytest.approx(0.2)


def test_edge_cost_and_deviation_integral_by_hand():
    # from d = 1 to d = −1 over 2 m: ∫|d| = two triangles of ½·1·1 = 1
    assert deviation_integral(1.0, -1.0, 2.0) == pytest.approx(1.0)
    assert deviation_integral(1.0, 3.0, 2.0) == pytest.approx(4.0)
    # length √(3² + 4²) = 5 plus weight·∫|d| = 0.5·(0 + 4)/2·3 = 3, the same in either direction
    assert edge_cost(0.0, 0.0, 3.0, 4.0, 0.5) == pytest.approx(8.0)
    assert edge_cost(3.0, 4.0, 0.0, 0.0, 0.5) == pytest.approx(8.0)


def test_inside_polygon_even_odd():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    pts = np.array([[1.0, 1.0], [3.0, 1.0], [-0.1, 1.0], [1.0, 1.99]])
    assert inside_polygon(square, pts).tolist() == [True, False, False, True]
