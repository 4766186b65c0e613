"""The test runner of tests/test_mutants.py: pytest sessions on request, each in a fork of this process.

Started in a copy of the repository (`python tests/mutant_runner.py`, that copy first on PYTHONPATH), it imports
the libraries the tests need once, then for every request line on stdin — {"args": [pytest arguments], "log":
a file for the session's output} — forks a child that runs `pytest.main(args)` and answers with one line,
{"code": its exit code}. The project's own modules are never imported here, only in the children: each one reads
the copy's files as they are when it starts (a mutant applied, or taken back). A fork instead of a new interpreter
saves about 1.5 s of imports a mutant.
"""

from __future__ import annotations

import json
import os
import sys

# the libraries of the killing tests (imported once, here); zenoh is not: forking its runtime is not safe
import hypothesis  # noqa: F401
import msgpack  # noqa: F401
import numpy  # noqa: F401
import pydantic  # noqa: F401
import pytest
import scipy.interpolate
import scipy.ndimage
import scipy.spatial  # noqa: F401
import shapely  # noqa: F401

PROJECT = {"common", "nodekit", "simulation", "remote", "services", "composition", "launch", "tools", "bench", "cli"}


def main() -> int:
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in PROJECT)
    if loaded:  # a child would run them, not the copy's files as mutated
        print(json.dumps({"error": f"project modules imported before forking: {loaded[:5]}"}), flush=True)
        return 1
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        job = json.loads(line)
        pid = os.fork()
        if pid == 0:  # the child: its output to the log, its exit code to the parent
            code = 3
            try:
                fd = os.open(job["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                code = int(pytest.main(job["args"]))
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"code": os.waitstatus_to_exitcode(status)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
