"""One recorded distributed run shared by the run/record/replay tests (a run costs ~30 s of the suite)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


@dataclass(frozen=True)
class RecordedRun:
    log: Path  # the MCAP of `fcp run --record`
    report: Path  # its run report
    rate_hz: float  # [Hz] perception rate of the scenario
    goal_s: float  # [m] where the drive ends


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory) -> RecordedRun:
    """`fcp run --record` of paper_comparative (10 Hz) up to its first obstacle, under the sim clock."""
    tmp = tmp_path_factory.mktemp("recorded_run")
    scenario = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    scenario["goal"]["s"] = 55.0
    sc = tmp / "scenario.json"
    sc.write_text(json.dumps(scenario))
    log, report = tmp / "L.mcap", tmp / "R.json"
    proc = subprocess.run(
        [sys.executable, "-m", "cli.main", "run", "--scenario", str(sc), "--record", str(log), "--report",
         str(report), "--endpoint", f"tcp/127.0.0.1:{_free_port()}",
         "--log-dir", str(tmp / "logs")],
        capture_output=True, text=True, cwd=ROOT, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return RecordedRun(log, report, float(scenario["perception"]["rate_hz"]), 55.0)
