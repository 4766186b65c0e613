"""launch/run.py: a run's services from a RunRequest, the scenario handed to them, one file per planning problem."""

from __future__ import annotations

from pathlib import Path

from launch.run import RunRequest, per_problem, planning_problems, scenario_for_services, service_specs
from launch.supervisor import PIPELINE, RECORDER
from services.vehicle_bridge.lockstep import STAGES

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "paper_comparative.json"


def _args(req: RunRequest, name: str, **files: Path | None) -> list[str]:
    specs = {s.name: s for s in service_specs(req, files.get("report"), files.get("plot"), files.get("record"))}
    return list(specs[name].args)


def test_a_lockstep_run_names_every_stage_the_bridge_waits_for_and_is_not_restarted():
    req = RunRequest(scenario=SCENARIO, seed=3, policy="risk", time_scale=2.0)
    specs = service_specs(req, Path("r.json"), None, Path("l.mcap"))
    assert [s.name for s in specs] == [RECORDER, *PIPELINE] and specs[0].first and not specs[0].restart
    bridge = _args(req, "vehicle_bridge", report=Path("r.json"), record=Path("l.mcap"))
    assert bridge[bridge.index("--lockstep-stages") + 1] == ",".join((*STAGES, RECORDER))
    assert bridge[bridge.index("--seed") + 1] == "3" and bridge[bridge.index("--time-scale") + 1] == "2.0"
    assert bridge[bridge.index("--report") + 1] == "r.json" and "--plot" not in bridge
    assert _args(req, "decision") == ["--policy", "risk"]
    assert not {s.name: s for s in specs}["vehicle_bridge"].restart  # a restarted lockstep bridge would start over


def test_a_wall_clock_run_restarts_its_bridge_and_a_mushr_run_passes_the_car():
    wall = RunRequest(scenario=SCENARIO, clock="wall", time_scale=1.0)
    specs = {s.name: s for s in service_specs(wall, None, None)}
    assert RECORDER not in specs and specs["vehicle_bridge"].restart
    assert "--lockstep-stages" not in specs["vehicle_bridge"].args
    car = RunRequest(scenario=SCENARIO, bridge="mushr", clock="wall", car_name="car1", obstacle_cars="car2")
    bridge = _args(car, "vehicle_bridge")
    assert bridge[:4] == ["--bridge", "mushr", "--scenario", str(SCENARIO)] and "--prediction" not in bridge
    assert bridge[bridge.index("--car-name") + 1] == "car1" and bridge[bridge.index("--obstacle-cars") + 1] == "car2"


def test_a_live_view_alone_starts_a_recorder_that_writes_no_file():
    assert _args(RunRequest(scenario=SCENARIO, foxglove=9001), RECORDER) == ["--foxglove", "9001"]


def test_a_json_scenario_is_handed_to_the_services_as_it_is():
    scenario, path = scenario_for_services(SCENARIO, None)
    assert path == SCENARIO and scenario.name == "paper_comparative"
    assert planning_problems(SCENARIO, None) == []  # a JSON scenario: one drive
    assert per_problem(Path("out/L.mcap"), 7) == Path("out/L.7.mcap") and per_problem(None, 7) is None
