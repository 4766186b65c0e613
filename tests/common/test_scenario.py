"""Scenario model: the example files validate; malformed ones fail with file and field."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from common.scenario import ScenarioError, load_scenario, parse_scenario

SCENARIOS = sorted((Path(__file__).parents[2] / "scenarios").glob("*.json"))


def _base() -> dict:
    return json.loads((Path(__file__).parents[2] / "scenarios" / "paper_comparative.json").read_text())


def test_examples_are_present():
    assert {p.stem for p in SCENARIOS} >= {"paper_comparative", "curved_road", "pedestrians", "mushr_track"}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_example_scenarios_validate(path):
    sc = load_scenario(path)
    assert sc.format == "fcp-scenario/1"
    assert sc.name == path.stem
    assert sc.road.right_limit < sc.road.left_limit


def test_defaults_follow_schema():
    data = _base()
    del data["perception"]
    data["ego"].pop("vehicle")
    del data["time_limit"], data["seed"]
    data["obstacles"] = [{"id": "p", "kind": "pedestrian", "frenet": {"s": 3, "d": 1}}]
    sc = parse_scenario(data)
    assert sc.perception.rate_hz == 10.0 and sc.perception.range == 100.0
    assert sc.ego.vehicle.length == 4.5 and sc.ego.vehicle.max_steer == 0.6
    assert sc.obstacles[0].size == (0.5, 0.5)
    assert sc.obstacles[0].frenet.heading == 0.0
    assert sc.time_limit == 60.0 and sc.seed == 0


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["obstacles"][1].update(pose={"x": 1.0, "y": 2.0}), "obstacles.1"),
        (lambda d: d["obstacles"][0].pop("frenet"), "obstacles.0"),
        (lambda d: d["obstacles"][2]["frenet"].update(s="far"), "obstacles.2.frenet.s"),
        (lambda d: d["ego"]["vehicle"].update(width=-1.0), "ego.vehicle.width"),
        (lambda d: d.update(format="fcp-scenario/3"), "format"),
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d["reference_path"].update(waypoints=[[0, 0]]), "reference_path.waypoints"),
        (lambda d: d["obstacles"][3]["motion"].update(type="teleport"), "obstacles.3.motion"),
        (lambda d: d["obstacles"][1].update(id="parked_1"), "duplicate obstacle ids"),
        (lambda d: d["road"].update(right_limit=9.0), "road"),
    ],
)
def test_malformed_scenario_names_file_and_field(tmp_path, mutate, field):
    data = _base()
    mutate(data)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    with pytest.raises(ScenarioError) as err:
        load_scenario(f)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{f}: ")
    assert field in msg


def test_unreadable_and_invalid_json(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.json")
    f = tmp_path / "broken.json"
    f.write_text("{ not json")
    with pytest.raises(ScenarioError, match="invalid JSON at line 1"):
        load_scenario(f)


def test_randomized_moves_only_listed_obstacles_within_ranges():
    sc = load_scenario(SCENARIOS[[p.stem for p in SCENARIOS].index("pedestrians")])
    data = sc.model_dump()
    data["randomize"] = {"ids": ["parked_1"], "s": 10.0, "d": 2.0, "heading": 0.2}
    sc = parse_scenario(data)
    base = {o.id: o for o in sc.obstacles}
    rng = np.random.default_rng(7)
    seen = []
    for _ in range(50):
        trial = {o.id: o for o in sc.randomized(rng).obstacles}
        moved = trial["parked_1"].frenet
        assert abs(moved.s - 30.0) <= 5.0 and abs(moved.d + 0.8) <= 1.0 and abs(moved.heading) <= 0.1
        seen.append(moved.s)
        assert trial["ped_r0"] == base["ped_r0"]
    assert np.std(seen) > 1.0


# -- physical validation ---------------------------------------------------------------------
def _load(tmp_path, data) -> object:
    f = tmp_path / "s.json"
    f.write_text(json.dumps(data))
    return load_scenario(f)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d["reference_path"].update(waypoints=[[1.0, 1.0]] * 3), "reference_path: waypoints 0 and 1 coincide"),
        (lambda d: d["reference_path"].update(waypoints=[[0, 0], [10, 0], [10, 0], [160, 0]]), "waypoints 1 and 2"),
        (lambda d: d["reference_path"].update(waypoints=[[0, 0], [0, 3e4]]), "at most 20000 m"),
        (lambda d: d["obstacles"][0].update(length=1e308), "obstacles.0.length"),
        (lambda d: d["obstacles"][0]["frenet"].update(s=float("nan")), "obstacles.0.frenet.s"),
        (lambda d: d["obstacles"][0]["frenet"].update(d=float("inf")), "obstacles.0.frenet.d"),
        (lambda d: d["ego"]["start"].update(d=50.0), "ego.start.d = 50 m is off the road"),
        (lambda d: d["ego"]["start"].update(s=500.0), "ego.start.s = 500 m is outside"),
        (lambda d: d["ego"]["start"].update(speed=1e6), "ego.start.speed"),
        (lambda d: d["goal"].update(s=-5.0), "goal.s = -5 m must be ahead"),
        (lambda d: d["goal"].update(s=1000.0), "on the route"),
        (lambda d: d["ego"]["vehicle"].update(lf=3.0), "wheelbase"),
        (lambda d: d["ego"]["vehicle"].update(length=0.01), "ego.vehicle.length"),
        (lambda d: d["ego"]["vehicle"].update(max_steer=3.0), "ego.vehicle.max_steer"),
        (lambda d: d["perception"].update(position_noise_std=-0.1), "perception.position_noise_std"),
        (lambda d: d["perception"].update(rate_hz=1e9), "perception.rate_hz"),
        (lambda d: d["road"].update(right_limit=-0.5, left_limit=0.5), "narrower than the ego"),
        (lambda d: d.update(time_limit=1e9), "time_limit"),
        (lambda d: d.update(seed=-1), "seed"),
    ],
)
def test_physically_meaningless_values_fail_naming_file_and_field(tmp_path, mutate, needle):
    data = _base()
    mutate(data)
    with pytest.raises(ScenarioError) as err:
        _load(tmp_path, data)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 's.json'}: ")
    assert needle in msg, msg


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_public_scenarios_raise_no_warning(path):
    assert load_scenario(path).warnings() == []


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["ego"]["start"].update(d=-2.2), "ego.start.d"),  # on the edge: overhangs the road
        (lambda d: d["ego"]["start"].update(heading=3.0), "ego.start.heading"),
        (lambda d: d["ego"].update(cruise_speed=20.0), "ego.cruise_speed"),
        (lambda d: d["obstacles"][0]["frenet"].update(s=900.0), "obstacles.0.frenet.s"),
        (lambda d: d["randomize"].update(ids=["nobody"]), "randomize.ids"),
    ],
)
def test_unusual_values_warn_one_line_naming_the_field(tmp_path, mutate, field):
    data = _base()
    mutate(data)
    warnings = _load(tmp_path, data).warnings()
    assert len(warnings) == 1 and warnings[0].startswith(f"{field}: ") and "\n" not in warnings[0], warnings


def test_commonroad_sized_scenario_validates():
    """A 5 km road with 2,000 obstacles, a 16 m bus at 30 m/s, a four-lane road: legal."""
    data = _base()
    data["reference_path"]["waypoints"] = [[float(x), 0.002 * x] for x in range(0, 5001, 5)]
    data["road"] = {"right_limit": -7.0, "left_limit": 7.0, "lane_width": 3.5}
    data["ego"]["vehicle"].update(length=16.0, width=2.55, lf=3.0, lr=4.5, max_speed=30.0)
    data["ego"]["start"].update(speed=25.0)
    data["ego"]["cruise_speed"] = 30.0
    data["obstacles"] = [{"id": f"o{i}", "kind": "vehicle" if i % 3 else "pedestrian",
                          "frenet": {"s": 2.5 * i, "d": -5.0 if i % 2 else 5.0}} for i in range(2000)]
    data["randomize"] = None
    data["goal"] = {"s": 4900.0}
    data["perception"]["range"] = 200.0
    sc = parse_scenario(data)
    assert len(sc.obstacles) == 2000 and sc.reference_path.length > 5000


# -- version 2 ------------------------------------------------------------------------------
def _v2(**update) -> dict:
    data = _base()
    data["format"] = "fcp-scenario/2"
    data.update(update)
    return data


def test_version_2_loads_a_road_profile_a_trajectory_a_timed_goal_and_the_source():
    data = _v2(goal={"s": 100.0, "s_max": 120.0, "time": {"lo": 10.0, "hi": 14.0}, "speed": {"lo": 5.0, "hi": 9.0}},
               source={"format": "commonroad", "file": "X.xml", "benchmark_id": "X", "planning_problem_id": 7,
                       "dt": 0.1, "vehicle_type": 2})
    data["road"]["profile"] = {"s": [0.0, 50.0, 100.0], "right": [-2.5, -1.0, -2.5], "left": [5.25, 3.0, 5.25]}
    data["obstacles"].append({"id": "moving", "kind": "vehicle", "pose": {"x": 0, "y": 0}, "motion": {
        "type": "trajectory", "states": [{"t": 0, "x": 1, "y": 2, "yaw": 0}, {"t": 1, "x": 2, "y": 2, "yaw": 0}]}})
    sc = parse_scenario(data)
    road = sc.road.limits()
    right, left = road.at(np.array([0.0, 25.0, 50.0, 200.0]))
    np.testing.assert_allclose(right, [-2.5, -1.75, -1.0, -2.5])
    np.testing.assert_allclose(left, [5.25, 4.125, 3.0, 5.25])
    assert road.narrowest(40.0, 60.0) == (-1.0, 3.0)
    assert sc.source.vehicle_type == 2 and sc.goal.timed
    assert list(sc.goal.reached([99.0, 110.0, 110.0, 110.0, 121.0], [12.0, 12.0, 9.0, 12.0, 12.0],
                                [6.0, 6.0, 6.0, 10.0, 6.0])) == [False, True, False, False, False]


def test_a_version_1_file_still_loads_and_its_goal_is_passing_s():
    sc = load_scenario(Path(__file__).parents[2] / "scenarios" / "paper_comparative.json")
    assert not sc.goal.timed and sc.road.profile is None
    assert sc.road.limits().at(np.array([0.0, 1e4]))[0].tolist() == [sc.road.right_limit] * 2
    assert list(sc.goal.reached([sc.goal.s - 1, sc.goal.s + 500], [0.0, 1e3], [0.0, 0.0])) == [False, True]


def test_goal_pace_keeps_an_early_car_in_the_region_as_the_window_opens_and_never_waits_at_a_stand():
    goal = parse_scenario(_v2(goal={"s": 100.0, "s_max": 120.0, "time": {"lo": 10.0, "hi": 14.0}})).goal
    # the fastest that is still 2 m short of the region's end 0.5 s after the window opens
    assert goal.pace(0.0, 0.0, 20.0) == pytest.approx(118.0 / 10.5)
    assert goal.pace(0.0, 0.0, 8.0) == 8.0  # not above the cruise speed that reaches the region in time
    assert goal.pace(0.0, 0.0, 5.0) == pytest.approx(1.05 * 100.0 / 14.0)  # cruising would be too late
    assert goal.pace(105.0, 13.0, 8.0) == 8.0  # the window is open: cruise on
    # inside the region long before its window: half the cruise speed, not a stand in the lane (the goal is
    # missed rather than the car waiting with traffic behind it)
    assert goal.pace(110.0, 0.0, 8.0) == 4.0
    assert goal.pace(119.0, 9.0, 8.0) == 4.0
    open_ahead = parse_scenario(_v2(goal={"s": 100.0, "time": {"lo": 50, "hi": 60}, "speed": {"lo": 3, "hi": 4}})).goal
    assert open_ahead.pace(0.0, 0.0, 10.0) == 10.0  # no end: any s beyond 100 m will do
    assert open_ahead.pace(0.0, 0.0, 10.0, road_end=150.0) == 5.0  # the route ends: the floor, half of cruise
    assert open_ahead.pace(100.0, 0.0, 10.0) == 4.0  # in the region within the speed interval
    assert open_ahead.pace(80.0, 0.0, 10.0) == pytest.approx(math.sqrt(16.0 + 2.0 * 20.0))  # coming down to it
    assert open_ahead.pace(0.0, 0.0, 2.0) == 3.0  # not below it either
    stop = parse_scenario(_v2(goal={"s": 100.0, "s_max": 101.0, "time": {"lo": 0, "hi": 100},
                                    "speed": {"lo": 0, "hi": 0}})).goal
    assert stop.pace(100.5, 1.0, 8.0) == 1e-3  # a goal at rest: a stop (1 mm/s) in the middle of the region
    assert stop.pace(92.5, 1.0, 8.0) == pytest.approx(4.0)  # braked for at 1 m/s²


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["road"].update(profile={"s": [0, 1], "right": [-1, -1], "left": [1, 1]}), "road.profile: needs format"),
    (lambda d: d["goal"].update(time={"lo": 1, "hi": 2}), "goal.time: needs format"),
    (lambda d: d["obstacles"][0].update(motion={"type": "trajectory", "states": [{"t": 0, "x": 0, "y": 0, "yaw": 0}]}),
     "obstacles.0.motion: needs format"),
])
def test_a_version_1_file_using_a_version_2_field_names_it(tmp_path, mutate, field):
    data = _base()
    mutate(data)
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ScenarioError, match=rf"^{path}: {field} 'fcp-scenario/2'"):
        load_scenario(path)


@pytest.mark.parametrize("profile, field", [
    ({"s": [0, 0], "right": [-1, -1], "left": [1, 1]}, "road.profile: Value error, s must increase|road.profile: s must"),
    ({"s": [0, 1], "right": [-1], "left": [1, 1]}, "road.profile: s, right and left need one value per row"),
    ({"s": [0, 1], "right": [-1, 2], "left": [1, 1]}, "road.profile: row 1: right must be below left"),
    ({"s": [0, 1], "right": [-9, -1], "left": [1, 1]}, "road: profile reaches"),
])
def test_a_bad_road_profile_names_the_field(profile, field):
    data = _v2()
    data["road"]["profile"] = profile
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(data)


def test_a_trajectorys_future_is_its_given_states_within_the_horizon_from_where_it_is_now():
    data = _v2()
    data["obstacles"][0]["motion"] = {"type": "trajectory", "states": [
        {"t": 1, "x": 0, "y": 0, "yaw": 0}, {"t": 2, "x": 10, "y": 0, "yaw": 0}, {"t": 3, "x": 10, "y": 5, "yaw": 0}]}
    motion = parse_scenario(data).obstacles[0].motion
    assert motion.future(0.5, 2.0) is None  # not in the scene yet
    future = motion.future(1.5, 1.0)  # from where it is, the given state at t = 2, up to where it is at 2.5
    np.testing.assert_allclose(future, [[0.0, 5.0, 0.0], [0.5, 10.0, 0.0], [1.0, 10.0, 2.5]])
    assert not future.flags.writeable
    np.testing.assert_allclose(motion.future(2.5, 5.0), [[0.0, 10.0, 2.5], [0.5, 10.0, 5.0]])  # then it vanishes
    held = motion.model_copy(update={"vanish": False}).future(2.5, 1.0)
    np.testing.assert_allclose(held, [[0.0, 10.0, 2.5], [0.5, 10.0, 5.0], [1.0, 10.0, 5.0]])  # held at its last


def test_a_trajectory_must_go_forward_in_time():
    data = _v2()
    data["obstacles"][0]["motion"] = {"type": "trajectory", "states": [{"t": 1, "x": 0, "y": 0, "yaw": 0},
                                                                       {"t": 1, "x": 1, "y": 0, "yaw": 0}]}
    with pytest.raises(ScenarioError, match=r"obstacles\.0\.motion\.trajectory: states\.1\.t must be after"):
        parse_scenario(data)
