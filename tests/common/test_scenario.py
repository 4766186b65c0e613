"""Scenario model: the example files validate; malformed ones fail with file and field."""

import json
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
        (lambda d: d.update(format="fcp-scenario/2"), "format"),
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
