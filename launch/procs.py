"""Which processes belong to a run: every process whose environment carries the run's id ($FCP_RUN_ID,
set by the run's supervisor for each service it starts, replacements included), read from /proc.

What `fcp bench swap` reports as left over and what the ownership tests check after a run ends: by the
run's own mark, not by a process name over the whole machine (other runs, other users' services).
Linux only (/proc); elsewhere nothing is found.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from common.transport import RUN_ENV

PROC = Path("/proc")


def _running(pid: int) -> bool:
    """The process exists and is no zombie (a zombie has ended; only its exit status waits for a reaper)."""
    try:
        stat = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def processes_of_run(run_id: str) -> list[int]:
    """The pids of the running processes started for run `run_id` (their $FCP_RUN_ID), sorted."""
    if not run_id:
        raise ValueError("a run id is needed: every process outside a run would match an empty one")
    mark = f"{RUN_ENV}={run_id}".encode()
    found = []
    for entry in PROC.iterdir() if PROC.is_dir() else ():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes()
        except OSError:  # gone meanwhile, or another user's
            continue
        if mark in env.split(b"\0") and _running(int(entry.name)):
            found.append(int(entry.name))
    return sorted(found)


def wait_run_ended(run_id: str, timeout: float) -> list[int]:
    """Wait up to `timeout` [s] for no process of `run_id` to run; the pids still running then ([]: none)."""
    deadline = time.monotonic() + timeout
    while True:
        left = processes_of_run(run_id)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)
