"""Shared pieces of the deployment tests: the deploy/ files, certificates, Zenoh configs made from
the deploy/zenoh profiles, and service processes (optionally inside a network namespace)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
PROFILES = DEPLOY / "zenoh"


@dataclass
class Deploy:
    """Paths of the deploy/ folder and helpers that instantiate its profiles for a test."""

    root: Path = ROOT
    deploy: Path = DEPLOY
    profiles: Path = PROFILES

    def profile(self, name: str, out: Path, *, certs: Path | None = None, listen: Sequence[str] = (),
                connect: Sequence[str] = (), extra: dict[str, object] | None = None) -> Path:
        """deploy/zenoh/<name>.json5 with its /certs/self paths moved to `certs` and its endpoints
        replaced, written as JSON to `out` (Zenoh reads JSON5, so any JSON is a valid profile)."""
        cfg = zenoh.Config.from_file(str(PROFILES / f"{name}.json5"))
        if certs is not None:
            tls = json.loads(cfg.get_json("transport/link/tls"))
            for key, value in tls.items():
                if isinstance(value, str) and value.startswith("/certs/self/"):
                    moved = certs / value.removeprefix("/certs/self/")
                    cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(str(moved)))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        for key, value in (extra or {}).items():
            cfg.insert_json5(key, json.dumps(value))
        out.write_text(str(cfg))
        return out

    @staticmethod
    def compose_cli() -> list[str]:
        """`docker compose` where the plugin exists, else `docker-compose`; fails with the install hint."""
        if shutil.which("docker"):
            probe = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True, timeout=30, check=False)
            if probe.returncode == 0:
                return ["docker", "compose"]
        if shutil.which("docker-compose"):
            return ["docker-compose"]
        pytest.fail("neither `docker compose` nor `docker-compose` is installed (apt-get install docker-compose)")

    def make_certs(self, out: Path, *sans: str) -> Path:
        """Run deploy/make-certs.sh into `out` (extra router SANs like IP:10.0.0.1); returns `out`."""
        cmd = ["bash", str(DEPLOY / "make-certs.sh"), "--out", str(out), "--days", "2"]
        for san in sans:
            cmd += ["--san", san]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 0, proc.stderr
        return out


@pytest.fixture(scope="session")
def deploy() -> Deploy:
    return Deploy()


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory, deploy: Deploy) -> Path:
    """A CA and every identity's certificate from deploy/make-certs.sh (router valid for 127.0.0.1)."""
    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed for the certificates (.ci/run installs it)")
    return deploy.make_certs(tmp_path_factory.mktemp("certs") / "certs")


class Services:
    """Service processes of one test: `python -m services.NAME ...`, optionally in a network namespace.

    Output goes to log_dir/NAME.log; `stop()` sends SIGTERM, then SIGKILL after a grace period.
    """

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, label: str, argv: Sequence[str], netns: str | None = None, pipe: bool = False
              ) -> subprocess.Popen:
        """`python ARGV` (in `netns`); output to the log, or to proc.stdout (text) when `pipe`."""
        cmd = [sys.executable, *argv]
        if netns is not None:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
        with open(self.log_dir / f"{label}.log", "ab") as out:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE if pipe else out,
                                    stderr=out if pipe else subprocess.STDOUT, env=env, text=pipe,
                                    start_new_session=True)
        self.procs[label] = proc
        return proc

    def service(self, name: str, *args: str, netns: str | None = None, label: str | None = None
                ) -> subprocess.Popen:
        return self.start(label or name, ["-m", f"services.{name}", *args], netns=netns)

    def logs(self, tail: int = 15) -> str:
        parts = []
        for label in self.procs:
            path = self.log_dir / f"{label}.log"
            lines = path.read_text(errors="replace").splitlines()[-tail:] if path.exists() else []
            parts.append(f"--- {label} (exit {self.procs[label].poll()}) ---\n" + "\n".join(lines))
        return "\n".join(parts)

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                _signal_group(proc, signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=8)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(timeout=5)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)  # `ip netns exec` execs the command, but be sure children go too
    except ProcessLookupError:
        if proc.poll() is None:
            proc.send_signal(sig)


@pytest.fixture
def services(tmp_path: Path):
    s = Services(tmp_path / "logs")
    try:
        yield s
    finally:
        s.stop()
