"""`fcp run` end to end: every stage its own process over Zenoh on loopback. Under the sim clock the drive is
`fcp sim`'s, bit for bit; under the wall clock it runs in real time and keeps the car safe."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from common.metrics import drive_differences

ROOT = Path(__file__).parents[2]
STAGES = {"perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge"}
MUSHR = ROOT / "scenarios" / "mushr_track.json"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fcp(*args: str, tmp: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], check=False, capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout, env={**os.environ, "TMPDIR": str(tmp)})


def check_services(r: dict) -> None:
    assert set(r["services"]) == STAGES
    assert len({s["pid"] for s in r["services"].values()}) == len(STAGES)  # distinct processes
    for name, s in r["services"].items():
        assert s["published"] > 0 and s["rejected"] == 0 and s["final"], (name, s)


@pytest.mark.integration
def test_fcp_run_under_the_sim_clock_computes_the_report_fcp_sim_computes(tmp_path):
    report, expected, tmp = tmp_path / "report.json", tmp_path / "sim.json", tmp_path / "tmp"
    tmp.mkdir()
    run = fcp("run", "--scenario", str(MUSHR), "--seed", "3", "--policy", "risk", "--report", str(report),
              "--endpoint", f"tcp/127.0.0.1:{free_port()}", tmp=tmp)
    assert run.returncode == 0, run.stdout + run.stderr
    # without --log-dir the services log to a temporary folder, which goes with a drive that passed
    assert list(tmp.iterdir()) == [] and "the services' logs" not in run.stdout, run.stdout
    assert "distributed, sim clock]: passed" in run.stdout
    sim = fcp("sim", "--scenario", str(MUSHR), "--seed", "3", "--policy", "risk", "--report", str(expected),
              "--quiet", tmp=tmp)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    r, s = json.loads(report.read_text()), json.loads(expected.read_text())
    assert drive_differences(s, r) == []
    assert r["clock"] == "sim" and r["passed"] and r["planner_stats"]["cycles"] > 150
    check_services(r)


@pytest.mark.integration
def test_fcp_run_under_the_wall_clock_drives_in_real_time_and_stays_safe(tmp_path):
    """The real-time path: what it computes depends on the machine's load, so only what load must not change
    is asserted — the drive ends with a report, the car hits nothing and stays on the road."""
    report = tmp_path / "report.json"
    run = fcp("run", "--scenario", str(MUSHR), "--clock", "wall", "--time-scale", "2", "--report", str(report),
              "--endpoint", f"tcp/127.0.0.1:{free_port()}", tmp=tmp_path)
    r = json.loads(report.read_text())
    assert r["clock"] == "wall" and "distributed, wall clock]" in run.stdout, run.stdout + run.stderr
    assert not r["collision"] and not r["left_road"], run.stdout
    assert r["planner_stats"]["cycles"] > 0
    check_services(r)
