"""The Zenoh router as a fault: SIGKILLed under a running sim-clock drive and started again on its port.

Every service is a client of that one router. While it is gone nothing moves: no step goes on without the
tracker's command, so the simulated car stands where it was. Started again, the sessions reconnect, the step
that was in flight is sent again (services/vehicle_bridge/lockstep.py's resend) and the drive goes on — and it
computes exactly what `fcp sim` computes, the router's death costing time, not the drive: had the car moved one
step on a command it did not get, or a stage handled an input twice, the report would differ.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.metrics import drive_differences
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor
from remote.sim_clock import clock_state

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]
SCENARIO = ROOT / "scenarios" / "paper_comparative.json"
KILL_AFTER = 5.0  # [s] of simulated time: the car among the parked cars
DOWN_FOR = 2.0  # [s] of wall time without a router


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router(endpoint: str, log: Path) -> subprocess.Popen:
    with open(log, "ab") as out:
        proc = subprocess.Popen([sys.executable, "-m", "cli.main", "router", "--listen", endpoint], cwd=ROOT,
                                stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30.0
    port = int(endpoint.rsplit(":", 1)[1])
    while True:  # listening
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)


def test_the_router_killed_and_restarted_under_a_drive_costs_time_not_the_result(tmp_path, wait_for):
    endpoint, report = f"tcp/127.0.0.1:{free_port()}", tmp_path / "report.json"
    log = tmp_path / "router.log"
    rt = router(endpoint, log)
    bridge = ["--scenario", str(SCENARIO), "--report", str(report), "--time-scale", "2"]
    specs = [ServiceSpec(n, bridge if n == "vehicle_bridge" else []) for n in PIPELINE]
    try:
        with Supervisor(specs, endpoint=endpoint, namespace="ego", log_dir=tmp_path / "logs", own_router=False,
                        restart=False) as sup:
            state = wait_for(lambda: (c := clock_state(sup.session, "ego", sup.run_id)) and c.t >= KILL_AFTER and c,
                             timeout=120.0, every=0.05, what=f"the drive at {KILL_AFTER} s")
            rt.send_signal(signal.SIGKILL)
            rt.wait(timeout=10)
            time.sleep(DOWN_FOR)
            assert all(p.popen.poll() is None for p in sup.procs.values()), "a service died with the router"
            assert not report.exists()
            rt = router(endpoint, log)
            back = wait_for(lambda: clock_state(sup.session, "ego", sup.run_id), timeout=60.0, every=0.1,
                            what="the bridge's clock again, through the new router")
            assert back.t >= state.t
            wait_for(report.exists, timeout=180.0, every=0.2, what="the drive's end")
            time.sleep(0.3)
            end = clock_state(sup.session, "ego", sup.run_id)
            assert end is not None and end.resent >= 1, end  # the step lost with the router, sent again
    finally:
        rt.terminate()
        rt.wait(timeout=10)
    r = json.loads(report.read_text())
    assert r["passed"] and r["error"] is None, r
    sim = subprocess.run([sys.executable, "-m", "cli.main", "sim", "--scenario", str(SCENARIO), "--report",
                          str(tmp_path / "sim.json"), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         check=False)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    assert drive_differences(json.loads((tmp_path / "sim.json").read_text()), r) == []
