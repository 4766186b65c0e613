"""The Boundary Generator's own settings reach the Path Optimizer: with `fcp service bounds --config F` the
distributed drive (sim clock) is the in-process drive planned with F's bounds settings — the optimizer re-runs
Algorithm 1 (a held risk side, the road edges pulled in by the ego's yaw) with the settings each corridor was built
with (`CorridorMsg.bounds`), not its own defaults."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from common.metrics import drive_differences
from common.scenario import load_scenario
from composition.closed_loop import run_closed_loop
from composition.config import PlannerConfig
from composition.pipeline import Planner
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor

ROOT = Path(__file__).parents[2]
SCENARIO = ROOT / "scenarios" / "paper_comparative.json"
OVERRIDE = {"road_margin": 0.35, "ego_margin": 0.05}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def in_process(**bounds: object) -> dict:
    sc = load_scenario(SCENARIO)
    config = PlannerConfig.for_vehicle(sc.ego.vehicle)
    config = config.model_copy(update={"bounds": config.bounds.model_copy(update=bounds)})
    return json.loads(run_closed_loop(sc, Planner.for_scenario(sc, config)).report.model_dump_json())


@pytest.mark.integration
def test_a_bounds_override_is_planned_with_by_the_optimizer_too(tmp_path, wait_for):
    overridden = in_process(**OVERRIDE)
    assert drive_differences(in_process(), overridden) != []  # the override changes the drive
    config, report = tmp_path / "bounds.json", tmp_path / "report.json"
    config.write_text(json.dumps(OVERRIDE))
    args = {"vehicle_bridge": ["--scenario", str(SCENARIO), "--report", str(report)], "bounds": ["--config", str(config)]}
    specs = [ServiceSpec(n, args.get(n, [])) for n in PIPELINE]
    with Supervisor(specs, endpoint=f"tcp/127.0.0.1:{free_port()}", namespace="ego", log_dir=tmp_path / "logs",
                    restart=False):
        wait_for(report.exists, timeout=240.0, every=0.2, what="the drive's end")
    assert drive_differences(overridden, json.loads(report.read_text())) == []
