"""`fcp run` end to end: every stage its own process over Zenoh on loopback, the scenario passes."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
STAGES = {"perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge"}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.integration
def test_fcp_run_mushr_track_passes_with_one_process_per_stage(tmp_path):
    report, tmp = tmp_path / "report.json", tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "cli.main", "run", "--scenario", str(ROOT / "scenarios" / "mushr_track.json"),
         "--report", str(report), "--time-scale", "2", "--endpoint", f"tcp/127.0.0.1:{free_port()}"],
        check=False, capture_output=True, text=True, cwd=ROOT, timeout=240, env={**os.environ, "TMPDIR": str(tmp)},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # without --log-dir the services log to a temporary folder, which goes with a drive that passed
    assert list(tmp.iterdir()) == [] and "the services' logs" not in proc.stdout, proc.stdout
    r = json.loads(report.read_text())
    assert r["passed"] and not r["collision"] and not r["left_road"] and r["reached_goal"]
    assert set(r["services"]) == STAGES
    pids = [s["pid"] for s in r["services"].values()]
    assert len(set(pids)) == len(STAGES)  # distinct processes
    for name, s in r["services"].items():
        assert s["published"] > 0, name
        assert s["rejected"] == 0, name
    assert r["planner_stats"]["cycles"] > 50
    assert "passed" in proc.stdout
