"""`fcp run` end to end: every stage its own process over Zenoh on loopback. Under the sim clock the drive is
`fcp sim`'s, bit for bit; under the wall clock it runs in real time and keeps the car safe."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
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


@pytest.mark.integration
def test_an_optimizer_killed_with_the_sim_clock_paused_comes_back_and_the_drive_is_the_in_process_one(tmp_path):
    """The Path Optimizer SIGKILLed while the clock stands at 4 s: the supervisor starts a new one, the clock runs
    on, and the drive is exactly the in-process drive whose optimizer restarts there (no warm start)."""
    from common.scenario import load_scenario
    from common.transport import ZenohSettings, open_session, query_status
    from composition.closed_loop import ClosedLoopConfig, run_closed_loop
    from composition.pipeline import Planner
    from remote.sim_clock import clock_state, wait_paused

    scenario, report = ROOT / "scenarios" / "paper_comparative.json", tmp_path / "report.json"
    endpoint, run_id = f"tcp/127.0.0.1:{free_port()}", f"kill-{os.getpid()}"
    run = subprocess.Popen([sys.executable, "-m", "cli.main", "run", "--scenario", str(scenario), "--report",
                            str(report), "--endpoint", endpoint, "--run-id", run_id, "--pause-at", "4",
                            "--log-dir", str(tmp_path / "logs")],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        session = None
        for _ in range(300):
            try:
                session = open_session(ZenohSettings(mode="client", connect=(endpoint,), namespace="ego",
                                                     run_id=run_id))
                break
            except Exception:  # noqa: BLE001 — the run's router is not up yet
                assert run.poll() is None, run.stdout.read()
                time.sleep(0.2)
        assert session is not None
        try:
            paused = wait_paused(session, "ego", run_id, timeout=120.0)
            assert paused is not None and paused.t == pytest.approx(4.0)
            [old] = [d.pid for d in query_status(session, "ego", "optimizer", run_id=run_id)]
            os.kill(old, signal.SIGKILL)
            deadline = time.monotonic() + 60.0
            while not [d for d in query_status(session, "ego", "optimizer", run_id=run_id) if d.pid != old]:
                assert time.monotonic() < deadline, "no new optimizer"
                time.sleep(0.1)
            clock_state(session, "ego", run_id, resume="")
        finally:
            session.close()
        out, _ = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    r = json.loads(report.read_text())
    assert r["services"]["optimizer"]["restarts"] == 1, out
    sc = load_scenario(scenario)
    expected = run_closed_loop(sc, Planner.for_scenario(sc), config=ClosedLoopConfig(optimizer_restarts=(4.0,)))
    assert drive_differences(expected.report.model_dump(), r) == [], out
    undisturbed = run_closed_loop(sc, Planner.for_scenario(sc)).report.model_dump()
    assert drive_differences(undisturbed, r), "the restart changed nothing: it did not happen where it should"
