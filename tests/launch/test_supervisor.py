"""Ownership: the services a supervisor starts end with it, even when it is killed (SIGKILL)."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
CHILD = """
import json, sys
from launch.supervisor import ServiceSpec, Supervisor
sup = Supervisor([ServiceSpec("decision"), ServiceSpec("bounds")], endpoint=sys.argv[1], namespace="own")
sup.start()
assert sup.wait_alive(timeout=120.0)
print(json.dumps(sup.pids()), flush=True)
sys.stdin.read()  # until killed
"""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has ended; only its exit status waits for a reaper
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


def test_services_end_when_their_supervisor_is_killed(tmp_path):
    sup = subprocess.Popen([sys.executable, "-c", CHILD, f"tcp/127.0.0.1:{free_port()}"], cwd=REPO,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        pids = json.loads(sup.stdout.readline())
        assert set(pids) == {"decision", "bounds"} and all(_alive(p) for p in pids.values())
        sup.send_signal(signal.SIGKILL)
        sup.wait(timeout=30)
        deadline = time.monotonic() + 60.0
        while any(_alive(p) for p in pids.values()):
            assert time.monotonic() < deadline, f"services outlived their killed supervisor: {pids}"
            time.sleep(0.05)
    finally:
        if sup.poll() is None:
            sup.kill()
