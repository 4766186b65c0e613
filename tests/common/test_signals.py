"""common/signals.py: a stop requested from a signal handler, without the lock that deadlocked a service."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from common.signals import StopRequest

ROOT = Path(__file__).resolve().parents[2]
CHILD = """
import signal
from common.signals import StopRequest
stop = StopRequest()
signal.signal(signal.SIGTERM, stop.on_signal)
print("waiting", flush=True)
stop.wait()
print("stopped", flush=True)
"""


def test_a_stop_from_a_signal_handler_takes_no_lock_and_ends_a_wait():
    stop = StopRequest()
    with stop._event._cond:  # held, as inside Event.wait or an earlier handler's set, where a signal may land
        stop.on_signal()  # Event.set would block here for ever: the lock is this thread's own
    assert stop.is_set() and stop.wait(5.0)


def test_wait_times_out_until_set_from_a_thread():
    stop = StopRequest()
    t0 = time.monotonic()
    assert not stop.wait(0.1) and time.monotonic() - t0 >= 0.1
    stop.set()
    assert stop.wait(0) and stop.wait()


def test_a_burst_of_sigterms_ends_the_waiting_process():
    child = subprocess.Popen([sys.executable, "-c", CHILD], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "waiting"
        for _ in range(50):  # a supervisor's death sends two; more make a handler land inside another's work
            os.kill(child.pid, signal.SIGTERM)
        out, _ = child.communicate(timeout=60)
        assert out.strip() == "stopped" and child.returncode == 0
    finally:
        if child.poll() is None:
            child.kill()


def test_wait_set_ends_on_set_only():
    stop = StopRequest()
    stop.on_signal()
    assert not stop.wait_set(0.05)  # a signal alone: the shutdown it starts calls set
    stop.set()
    assert stop.wait_set(0)
