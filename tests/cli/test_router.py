"""`fcp router`: with a config file and no --listen it listens where the file says (the router stand-in
image of deploy/offline-images.sh runs `fcp router -c /zenoh/router.json5`, as zenohd takes it)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from common.transport import ZenohSettings, open_session

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_router_listens_on_the_endpoints_of_its_config_file(tmp_path):
    port = _free_port()
    cfg = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / "router.json5"))
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    path = tmp_path / "router.json5"
    path.write_text(str(cfg))
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "router", "-c", str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()  # printed once the router listens (pytest-timeout bounds a hang)
        assert line.strip() == f"router listening on the endpoints of {path}", line + proc.communicate()[0]
        open_session(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",))).close()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode in (0, -signal.SIGTERM), out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
