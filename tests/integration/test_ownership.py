"""Issue 14, ownership: every process a run starts ends with it — Ctrl-C of `fcp up` and `fcp demo` (SIGINT
to the process group, as a terminal sends it), SIGTERM of `fcp run`, an exception inside the supervisor.

"A process of the run" is any process whose environment carries the run's id (launch/procs.py), not a
process name over the whole machine: other runs and other users' services run beside these tests.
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

import pytest

from launch.procs import processes_of_run, wait_run_ended
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]
SCENARIO = ROOT / "scenarios" / "paper_comparative.json"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(verb: str, tmp_path: Path, run_id: str, endpoint: str, ns: str, *flags: str) -> subprocess.Popen:
    """`fcp VERB` as a terminal's foreground job: the leader of its own process group."""
    cmd = [sys.executable, "-m", "cli.main", verb, "--scenario", str(SCENARIO), "--endpoint", endpoint,
           "--namespace", ns, "--run-id", run_id, "--log-dir", str(tmp_path / "logs"), *flags]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def read_until(proc: subprocess.Popen, text: str, timeout: float) -> str:
    """The first stdout line of `proc` containing `text` (the lines before it are skipped)."""
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return line
    pytest.fail(f"no line with {text!r} from fcp: {''.join(seen)}")


@pytest.mark.parametrize(("verb", "flags", "stop", "when"), [
    ("up", (), "sigint-group", "all services up"),  # Ctrl-C of a running `fcp up`
    ("demo", ("--out", "{tmp}"), "sigint-group", None),  # Ctrl-C while `fcp demo` starts its services
    ("run", ("--report", "{tmp}/r.json"), "sigterm", "services up"),  # SIGTERM of `fcp run` driving
])
def test_no_process_of_the_run_outlives_ctrl_c_or_sigterm(tmp_path, verb, flags, stop, when, wait_for):
    run_id = f"own-{verb}-{uuid.uuid4().hex[:6]}"
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"own{uuid.uuid4().hex[:6]}"
    proc = start(verb, tmp_path, run_id, endpoint, ns, *(f.format(tmp=tmp_path) for f in flags))
    try:
        if when is not None:
            assert run_id in read_until(proc, when, 120.0)  # the run id is shown
        if verb == "up":  # and `fcp status` shows it for every service
            status = subprocess.run([sys.executable, "-m", "cli.main", "status", "--json", "--connect", endpoint,
                                     "--namespace", ns, "--timeout", "2"], capture_output=True, text=True, cwd=ROOT,
                                    timeout=60, check=True)
            services = json.loads(status.stdout)["services"]
            assert set(services) == set(PIPELINE) and {s["run_id"] for s in services.values()} == {run_id}
        # every service started: the run owns them all (the recorder too for demo)
        want = len(PIPELINE) + (verb == "demo")
        wait_for(lambda: len(processes_of_run(run_id)) >= want, 60.0, "the run's services", every=0.05)
        pids = processes_of_run(run_id)
        if stop == "sigint-group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        assert proc.returncode in (0, 130), proc.stdout.read()
        # the supervisor waits for its services: none is left when it returns
        assert processes_of_run(run_id) == [], f"left running from {pids}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in processes_of_run(run_id):  # a failed test leaves nothing behind either
            os.kill(pid, signal.SIGKILL)


def _child_run(parent: int) -> tuple[int, str] | None:
    """(pid, run id) of the `fcp run` that process `parent` started, None before it has."""
    for d in Path("/proc").iterdir():
        try:
            if not d.name.isdigit() or int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) != parent:
                continue
            argv = (d / "cmdline").read_bytes().decode().split("\0")
        except (OSError, ValueError, IndexError):
            continue
        if "run" in argv and "--run-id" in argv:
            return int(d.name), argv[argv.index("--run-id") + 1]
    return None


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_no_process_of_the_run_a_bench_started_outlives_the_bench(tmp_path, sig, wait_for):
    """`fcp bench swap` drives an `fcp run` of its own: the run ends with the bench however the bench ends (the
    run's parent-death signal and watchdog, `die_with_parent`), SIGTERMed or SIGKILLed."""
    # a road long enough that the drive would go on for minutes: the run must end with the bench, not its road
    bench = subprocess.Popen([sys.executable, "-m", "cli.main", "bench", "swap", "--swaps", "2", "--road-per-pair",
                              "1000", "--log-dir", str(tmp_path)], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    run_pid, run_id = None, None
    try:
        run_pid, run_id = wait_for(lambda: _child_run(bench.pid), 60.0, "the bench's fcp run", every=0.05)
        wait_for(lambda: len(processes_of_run(run_id)) >= len(PIPELINE), 60.0, "the run's services", every=0.05)
        os.kill(bench.pid, sig)
        bench.wait(timeout=60)
        wait_for(lambda: not processes_of_run(run_id) and not Path(f"/proc/{run_pid}").exists(), 30.0,
                 "the run and its services to end", every=0.1)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
        # a failed test leaves nothing behind either
        for pid in [*(processes_of_run(run_id) if run_id else []), *([run_pid] if run_pid else [])]:
            if Path(f"/proc/{pid}").exists():
                os.kill(pid, signal.SIGKILL)


def test_an_exception_in_the_supervised_block_ends_every_service():
    run_id = f"own-exc-{uuid.uuid4().hex[:6]}"
    with pytest.raises(RuntimeError, match="boom"), \
            Supervisor([ServiceSpec("decision"), ServiceSpec("bounds")], endpoint=f"tcp/127.0.0.1:{free_port()}",
                       namespace=f"own{uuid.uuid4().hex[:6]}", run_id=run_id) as sup:
        assert sup.wait_alive(timeout=60.0)
        assert sorted(processes_of_run(run_id)) == sorted(sup.pids().values())
        raise RuntimeError("boom")
    assert wait_run_ended(run_id, timeout=0.0) == []
