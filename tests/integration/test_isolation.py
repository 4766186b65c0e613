"""Issue 14, isolation: processes of another run on the same router and namespace change nothing in a run.

A foreign vehicle bridge (another scenario on the wall clock: its route, ego state and perception frames) and a
foreign tracker (its stop commands, at 50 Hz) of run `other` join the router of an `fcp run --record` (sim clock):
the run's services reject every message of theirs and count it per key, the run computes exactly what `fcp sim`
computes, and its recording holds only messages of its own run, all of them.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import msgpack
import pytest

from common import topics
from common.metrics import drive_differences
from launch.procs import processes_of_run
from services.recorder.log import read_log

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router_listens(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def test_a_process_of_another_run_on_the_same_router_changes_nothing(tmp_path, recorded_all_published):
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"iso{uuid.uuid4().hex[:6]}"
    run_id, other = f"iso-{uuid.uuid4().hex[:6]}", f"other-{uuid.uuid4().hex[:6]}"
    scenario = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    scenario["goal"]["s"] = 40.0  # a short drive: the foreign traffic runs during all of it
    sc = tmp_path / "scenario.json"
    sc.write_text(json.dumps(scenario))
    log, report = tmp_path / "L.mcap", tmp_path / "R.json"
    port = int(endpoint.rsplit(":", 1)[1])
    run = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "run", "--scenario", str(sc), "--record", str(log), "--report",
         str(report), "--time-scale", "2", "--endpoint", endpoint, "--namespace", ns, "--run-id", run_id,
         "--log-dir", str(tmp_path / "logs")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    foreign: list[subprocess.Popen] = []
    try:
        wait_for(lambda: router_listens(port) or run.poll() is not None, 60.0, "the run's router")
        zenoh = ["--connect", endpoint, "--namespace", ns, "--run-id", other]
        for service in (["vehicle_bridge", "--scenario", str(ROOT / "scenarios" / "curved_road.json"),
                         "--clock", "wall", "--start-timeout", "0.1"], ["tracker"]):
            with (tmp_path / f"foreign-{service[0]}.log").open("w") as out:
                foreign.append(subprocess.Popen([sys.executable, "-m", "cli.main", "service", *service, *zenoh],
                                                cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, start_new_session=True))
        assert run.wait(timeout=300) == 0, run.stdout.read()
        ended = {p.args[4]: (p.returncode, (tmp_path / f"foreign-{p.args[4]}.log").read_text()[-800:])
                 for p in foreign if p.poll() is not None}
        assert not ended, f"the foreign processes ran all along: {ended}"
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGTERM)
            run.wait(timeout=60)
        for p in foreign:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)
    r = json.loads(report.read_text())
    assert r["passed"] and not r["collision"] and r["reached_goal"] and r["run_id"] == run_id
    # nothing changed: the drive is the one `fcp sim` computes without them, bit for bit
    sim = subprocess.run([sys.executable, "-m", "cli.main", "sim", "--scenario", str(sc), "--report",
                          str(tmp_path / "sim.json"), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         check=False)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    assert drive_differences(json.loads((tmp_path / "sim.json").read_text()), r) == []
    s = r["services"]
    # the foreign frames, states, route and commands arrived, and were rejected where they would have been used
    assert s["perception_proc"]["rejected_by_key"][topics.objects(ns)] > 0
    assert s["perception_proc"]["rejected_by_key"][topics.vehicle_state(ns)] > 0
    assert s["tracker"]["rejected_by_key"][topics.vehicle_state(ns)] > 0
    assert s["vehicle_bridge"]["rejected_by_key"][topics.command(ns)] > 0
    assert s["recorder"]["rejected"] > 0
    # and nothing else: the stages downstream get no foreign scene, partition, corridor or path
    foreign_keys = {topics.objects(ns), topics.vehicle_state(ns), topics.reference(ns), topics.command(ns)}
    for name, entry in s.items():
        if name == "recorder":  # one subscription, fcp/**: what it kept is checked below
            continue
        assert {k for k, n in entry["rejected_by_key"].items() if n} <= foreign_keys, (name, entry)
    # the recording is this run's alone, and each service's final count is what it holds of it
    runs = {msgpack.unpackb(m.data)["header"]["run"] for m in read_log(log).messages if m.topic.startswith("fcp/")}
    assert runs == {run_id}
    recorded_all_published(s, ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge"))
    assert processes_of_run(run_id) == []
    for pid in processes_of_run(other):  # the foreign ones ended with their SIGTERM
        os.kill(pid, signal.SIGKILL)
