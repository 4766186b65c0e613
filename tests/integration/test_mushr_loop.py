"""The planner drives the emulated MuSHR car over its ROS interface (ROS 1 and ROS 2 bridge keys).

`fcp up --bridge mushr` runs every stage; the car-side emulator (rosbags only, its own keys) is
the car and the other cars, scores the run on its ground truth and measures the command stream.
The drive here ends 1 s after the emulator scored the scenario (the goal, about 15 s in); a drive of
FCP_MUSHR_SECONDS whatever the goal, e.g. the full 60 s check of the command stream, is

    FCP_MUSHR_SECONDS=60 pytest tests/integration/test_mushr_loop.py -k closed_loop
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from common import topics
from common.messages import CommandMsg, Header, VehicleStateMsg
from common.transport import ServiceRuntime, ZenohSettings, query_status
from services.vehicle_bridge.mushr import ODOMETRY, POSE_STAMPED, CarTopics, RosCodec, RosVersion

ROOT = Path(__file__).parents[2]
SCENARIO = ROOT / "scenarios" / "mushr_track.json"
CARS = "car2,car3,car4"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _emulator(endpoint: str, ros: str, report: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.mushr_emulator", "--connect", endpoint,
         "--scenario", str(SCENARIO), "--ros", ros, "--car-name", "car", "--obstacle-cars", CARS,
         "--report", str(report), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _wait_line(proc: subprocess.Popen, prefix: str, timeout: float) -> str:
    """The first stdout line starting with `prefix` (read on a thread, so the timeout holds)."""
    found: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            if line.startswith(prefix):
                found.append(line)
                return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout)
    if not found:
        pytest.fail(f"no {prefix!r} line within {timeout} s")
    return found[0]


@pytest.mark.integration
@pytest.mark.parametrize("ros", ["1", "2"])
def test_closed_loop_over_the_emulated_car_passes_mushr_track(ros, tmp_path):
    fixed = os.environ.get("FCP_MUSHR_SECONDS")  # a run this long; by default it ends 1 s after the goal
    seconds = float(fixed or 60.0)
    length = ("--duration", str(seconds)) if fixed else ("--duration", str(seconds), "--after-end", "1")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "up", "--bridge", "mushr", "--scenario", str(SCENARIO), "--ros", ros,
         "--car-name", "car", "--obstacle-cars", CARS, "--endpoint", endpoint, "--log-dir", str(tmp_path / "logs")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV, start_new_session=True,
    )
    emulator = None
    report = tmp_path / "emulator.json"
    try:
        assert "all services up" in _wait_line(up, "all services up", 90.0)
        emulator = _emulator(endpoint, ros, report, *length)
        out, err = emulator.communicate(timeout=seconds + 150.0)
        assert emulator.returncode == 0, out + err
    finally:
        if emulator is not None:
            _stop(emulator)
        _stop(up, signal.SIGINT)
    r = json.loads(report.read_text())
    emu = r["emulator"]
    print(f"ros {ros}: completion {r['completion_time']} s, min distance {r['metrics']['min_obstacle_distance']:.3f} m,"
          f" stream {emu['command_stream']}")
    assert r["passed"] and not r["collision"] and not r["left_road"] and r["reached_goal"], r
    assert emu["started"] and emu["scenario_ended"]
    assert emu["run_s"] >= seconds - 0.5 if fixed else emu["run_s"] < seconds  # by default ended by the goal
    stream = emu["command_stream"]
    assert stream["rejected"] == 0
    assert stream["rate_hz"] > 0.0, stream  # rate and gaps are figures of the report, not limits of a test


@pytest.mark.integration
def test_bridge_counts_malformed_ros_payloads_and_stops_a_car_that_loses_its_pose(zenoh_endpoint, tmp_path,
                                                                                    wait_for):
    """The bridge alone against the emulator, a test publisher in the tracker's place."""
    ns = f"m{os.getpid()}"
    settings = ZenohSettings(mode="client", connect=(zenoh_endpoint,), namespace=ns)
    codec = RosCodec(RosVersion.ROS1)
    report = tmp_path / "emulator.json"
    bridge = subprocess.Popen(
        [sys.executable, "-m", "services.vehicle_bridge", "--connect", zenoh_endpoint, "--namespace", ns,
         "--instance", "b1", "--bridge", "mushr", "--scenario", str(SCENARIO), "--ros", "1",
         "--car-name", "car", "--obstacle-cars", CARS],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
    )
    emulator = None
    states: list[VehicleStateMsg] = []
    stop = threading.Event()
    try:
        with ServiceRuntime("tracker_stand_in", settings) as rt:
            rt.subscribe_queue(topics.vehicle_state(ns), VehicleStateMsg, states.append, 100_000)
            pub = rt.publisher(topics.command(ns), CommandMsg)
            rt.start()
            assert bridge.stdout.readline().strip() == "ready vehicle_bridge b1"

            def command() -> None:  # the tracker: a steady 50 Hz stream asking to speed up gently
                while not stop.wait(0.02):
                    pub.put(CommandMsg(header=Header.for_cycle(1), speed=0.4, accel=0.5, steer=0.0, stop=False,
                                       reason="", path_cycle=1))

            commander = threading.Thread(target=command, daemon=True)
            commander.start()
            try:
                emulator = _emulator(zenoh_endpoint, "1", report, "--duration", "9", "--drop-pose-after", "7",
                                     "--start-timeout", "60")  # the pose dropped late enough for a loaded machine
                wait_for(lambda: len(states) > 20, timeout=30.0, what="vehicle states from the emulated car")

                junk_keys = [codec.key(CarTopics.of("car").pose, POSE_STAMPED), codec.key(CarTopics.of("car").odom, ODOMETRY),
                             codec.key(CarTopics.of("car3").pose, POSE_STAMPED)]
                for key in junk_keys:
                    for junk in (b"", b"\x01\x02\x03", os.urandom(200)):
                        rt.session.put(key, junk)
                seen = len(states)  # the car's states go on past the junk (until its pose is dropped)

                def rejected() -> int:
                    diag = [d for d in query_status(rt.session, ns, "vehicle_bridge") if d.instance == "b1"]
                    return diag[0].rejected if diag else 0

                wait_for(lambda: rejected() >= 9, timeout=10.0, what="9 rejected ROS payloads")
                wait_for(lambda: len(states) > seen + 10, timeout=10.0, what="vehicle states after the junk")
                out, err = emulator.communicate(timeout=90.0)
                assert emulator.returncode == 0, out + err
                diag = next(d for d in query_status(rt.session, ns, "vehicle_bridge") if d.instance == "b1")
                assert diag.rejected == 9 and diag.errors == 0
                for key in junk_keys:
                    assert diag.rejected_by_key[key] == 3
            finally:  # before the runtime undeclares the publisher the thread puts on
                stop.set()
                commander.join(timeout=5.0)
    finally:
        stop.set()
        if emulator is not None:
            _stop(emulator)
        _stop(bridge)
    r = json.loads(report.read_text())
    emu = r["emulator"]
    assert emu["started"] and max(st.speed for st in states) > 0.2  # the car drove before losing its pose
    lost = emu["pose_loss"]
    print(f"pose loss: {lost}, stream {emu['command_stream']}")
    assert lost["stop_latency_ms"] is not None, lost  # it stopped (how fast is the report's figure)
    assert emu["command_stream"]["rejected"] == 0
