"""The scenario's obstacles as converted (`common/commonroad/obstacles.py`): a trajectory obstacle moves as given in
the closed loop, and its given states are the future `--prediction recorded` predicts with, in `fcp sim` and
`fcp run` alike. Runs in the CommonRoad venv (`.ci/run`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from commonroad_helpers import write_cut_in_scenario, write_two_problems

from cli.main import main
from common import commonroad
from composition.closed_loop import run_closed_loop
from composition.pipeline import Planner


def test_a_trajectory_obstacle_of_the_file_moves_as_given_in_the_closed_loop(small):
    from simulation.world import World

    world = World(commonroad.convert(small).scenario)
    world.step(1.0)
    car = next(o for o in world.true_obstacles() if o.id == "4")
    assert (car.x, car.y) == (pytest.approx(20.0), pytest.approx(3.5))
    world.step(3.5)
    assert "4" not in {o.id for o in world.true_obstacles()}  # its trajectory ended at 4 s


# -- --prediction recorded -------------------------------------------------------------------------
def test_the_recorded_futures_foresee_a_cut_in_the_constant_velocity_prediction_sees_late(tmp_path):

    from composition.closed_loop import ClosedLoopConfig
    from simulation.drive import DriveConfig

    xml = tmp_path / "ZAM_FcpCutIn-1_1_T-1.xml"
    write_cut_in_scenario(xml)
    sc = commonroad.convert(xml).scenario
    reports = {p: run_closed_loop(sc, Planner.for_scenario(sc), config=ClosedLoopConfig(
        drive=DriveConfig(prediction=p))).report for p in ("cv", "recorded")}
    assert all(r.passed for r in reports.values()) and reports["recorded"].prediction == "recorded"
    # at constant velocity the car's lane change shows only over frames: the ego closes to half a metre of it;
    # told the car's future, it keeps more than 2 m
    cv, oracle = (reports[p].metrics.min_obstacle_distance for p in ("cv", "recorded"))
    assert cv < 1.0 and oracle > 2.0, (cv, oracle)


@pytest.mark.integration
def test_fcp_run_drives_every_planning_problem_with_the_recorded_futures_as_fcp_sim_does(tmp_path, free_endpoint):
    import subprocess

    from common.metrics import drive_differences

    xml = write_two_problems(tmp_path / "ZAM_Fcp-1_14_T-1.xml", tmp_path / "ZAM_Fcp-1_15_T-1.xml")
    run_json, sim_json = tmp_path / "run.json", tmp_path / "sim.json"
    root = Path(__file__).resolve().parents[3]
    common_args = ["--scenario", str(xml), "--prediction", "recorded"]
    run = subprocess.run([sys.executable, "-m", "cli.main", "run", *common_args, "--report", str(run_json),
                          "--endpoint", free_endpoint], capture_output=True, text=True, cwd=root,
                         timeout=600, check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    assert main(["sim", *common_args, "--report", str(sim_json), "--quiet"]) == 0
    r, s = json.loads(run_json.read_text()), json.loads(sim_json.read_text())
    assert sorted(r["planning_problems"]) == ["7", "9"]
    assert all(p["clock"] == "sim" and p["prediction"] == "recorded" for p in r["planning_problems"].values())
    assert drive_differences(s, r) == []
