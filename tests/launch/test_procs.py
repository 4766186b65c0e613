"""launch/procs.py: the processes of a run are found by their $FCP_RUN_ID, not by name."""

import os
import subprocess
import sys
import uuid

import pytest

from launch.procs import processes_of_run, wait_run_ended


def test_a_run_is_its_processes_environment_mark_and_nothing_else():
    run = f"t-{uuid.uuid4().hex[:8]}"
    sleeper = [sys.executable, "-c", "import sys; sys.stdin.read()"]
    ours = subprocess.Popen(sleeper, stdin=subprocess.PIPE, env=dict(os.environ, FCP_RUN_ID=run))
    other = subprocess.Popen(sleeper, stdin=subprocess.PIPE, env=dict(os.environ, FCP_RUN_ID=run + "-x"))
    try:
        assert processes_of_run(run) == [ours.pid]
        ours.stdin.close()
        ours.wait(timeout=30)  # reaped: gone; before that a zombie, which counts as ended too
        assert wait_run_ended(run, timeout=10.0) == []
        assert processes_of_run(run + "-x") == [other.pid]
    finally:
        for p in (ours, other):
            if p.poll() is None:
                p.kill()
                p.wait()
    with pytest.raises(ValueError, match="run id"):
        processes_of_run("")
