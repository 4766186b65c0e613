"""The compose topology on separate hosts: every service and the router in its own Linux network
namespace, with its own address on one bridge, reachable only over TCP through the router.

paper_comparative runs through it under the sim clock; cutting the tracker host's link holds the drive, which goes
on when the link returns and computes exactly what `fcp sim` computes. (The real-time stop on a lost link is the
watchdog's, measured by `fcp chaos`.)
Needs root (ip netns); skips, with the reason, only where network namespaces are forbidden.
All 10.x addresses live inside the namespaces this test creates; the host's own network is untouched.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from common.metrics import drive_differences

pytestmark = pytest.mark.multihost

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "paper_comparative.json"
SUBNET = "10.88.0"
HOSTS = ("router", "perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge", "observer")
STAGES = HOSTS[1:-1]
TIME_SCALE = 2.0
CUT_AT_X = 100.0  # [m] past the parked cars and the oncoming one, so a stop there meets nobody
CUT_FOR = 1.0  # [s] wall time the tracker host stays cut off

# Runs on the observer host: prints one JSON line per vehicle state, and the live services twice a second.
PROBE = textwrap.dedent("""
    import json, sys, threading, time
    from common import topics
    from common.codec import decode
    from common.messages import VehicleStateMsg
    from common.transport import ZenohSettings, list_alive, open_session
    ns, endpoint = sys.argv[1], sys.argv[2]
    session = open_session(ZenohSettings(mode="client", connect=(endpoint,), namespace=ns))
    lock = threading.Lock()
    def emit(obj):
        with lock:
            sys.stdout.write(json.dumps(obj) + "\\n")
            sys.stdout.flush()
    def on_state(sample):
        m = decode(sample.payload.to_bytes(), VehicleStateMsg)
        emit({"t": time.time(), "x": m.x, "speed": m.speed, "accel": m.accel, "stamp": m.stamp})
    session.declare_subscriber(topics.vehicle_state(ns), on_state)
    while True:
        emit({"t": time.time(), "alive": sorted({a.service for a in list_alive(session, ns, timeout=0.5)})})
        time.sleep(0.5)
""")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=False)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


@dataclass
class Hosts:
    """Network namespaces `<tag>-<host>` on a bridge that lives in its own namespace `<tag>-sw`."""

    tag: str
    made: list[str] = field(default_factory=list)

    def ns(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{HOSTS.index(host) + 1}"

    def build(self) -> None:
        sw = self.ns("sw")
        self._add(sw)
        _ip("-n", sw, "link", "add", "br0", "type", "bridge")
        _ip("-n", sw, "link", "set", "br0", "up")
        for i, host in enumerate(HOSTS):
            ns = self.ns(host)
            self._add(ns)
            _ip("-n", sw, "link", "add", f"p{i}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", sw, "link", "set", f"p{i}", "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.made.append(ns)

    def link(self, host: str, up: bool) -> None:
        _ip("-n", self.ns(host), "link", "set", "eth0", "up" if up else "down")

    def listeners(self, host: str) -> list[str]:
        out = subprocess.run(["ip", "netns", "exec", self.ns(host), "ss", "-Hltnu"], capture_output=True,
                             text=True, timeout=20, check=False).stdout
        return [line.split()[4] for line in out.splitlines() if line.strip()]

    def remove(self) -> None:
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)
        self.made.clear()


@pytest.fixture
def hosts():
    tag = f"fcp{uuid.uuid4().hex[:6]}"
    probe = _ip("netns", "add", f"{tag}-probe", check=False)
    if probe.returncode != 0:
        reason = f"network namespaces are not available here: ip netns add: {probe.stderr.strip()}"
        print(reason, file=sys.stderr)
        pytest.skip(reason)
    _ip("netns", "del", f"{tag}-probe", check=False)
    h = Hosts(tag)
    try:
        h.build()
        yield h
    finally:
        h.remove()


class Probe:
    """The observer's output lines, read on a thread; `states` in arrival order."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.states: list[dict] = []
        self.alive: set[str] = set()
        self.lines: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                if "alive" in obj:
                    self.alive = set(obj["alive"])
                else:
                    self.states.append(obj)

    def since(self, t: float) -> list[dict]:
        with self._lock:
            return [s for s in self.states if s["t"] >= t]

    def last(self) -> dict | None:
        with self._lock:
            return self.states[-1] if self.states else None


def test_paper_comparative_across_hosts_a_cut_link_costs_time_not_the_result(hosts, services, tmp_path, wait_for):
    """Under the sim clock, cutting the tracker host's link holds the drive (no step without its command) and,
    the link back, the drive goes on: its report is `fcp sim`'s, bit for bit."""
    router = f"tcp/{hosts.address('router')}:7447"
    client_cfg = str(ROOT / "deploy" / "zenoh" / "client.json5")
    report = tmp_path / "report.json"
    services.start("router", ["-m", "cli.main", "router", "--listen", router,
                              "--zenoh-config", str(ROOT / "deploy" / "zenoh" / "router.json5")],
                   netns=hosts.ns("router"))
    router_log = services.log_dir / "router.log"
    wait_for(lambda: "router listening" in router_log.read_text(errors="replace"), timeout=60.0, what="the router")
    for name in STAGES:
        extra = (["--scenario", str(SCENARIO), "--time-scale", str(TIME_SCALE), "--report", str(report)]
                 if name == "vehicle_bridge" else [])
        services.service(name, "--connect", router, "--zenoh-config", client_cfg, "--namespace", "ego", *extra,
                         netns=hosts.ns(name))
    probe_py = tmp_path / "probe.py"
    probe_py.write_text(PROBE)
    probe = Probe(services.start("observer", [str(probe_py), "ego", router], netns=hosts.ns("observer"), pipe=True))

    def running(cond):
        def check():
            dead = {n: p.poll() for n, p in services.procs.items() if p.poll() is not None}
            assert not dead, f"exited: {dead}\n{services.logs()}"
            return cond()
        return check

    wait_for(running(lambda: set(STAGES) <= probe.alive), timeout=120.0, what="every stage's liveliness token")
    # Each service host only dials out: the router is the one listener, on TCP.
    assert [ep.rsplit(":", 1)[1] for ep in hosts.listeners("router")] == ["7447"]
    for name in STAGES:
        assert hosts.listeners(name) == [], name

    # Drive until past the obstacles, then cut the tracker host off the network.
    wait_for(running(lambda: (s := probe.last()) and s["x"] >= CUT_AT_X and s["speed"] > 1.0), timeout=150.0,
             what=f"the car past x = {CUT_AT_X} m")
    t_cut = time.time()
    hosts.link("tracker", up=False)
    try:
        time.sleep(CUT_FOR)
    finally:
        t_up = time.time()
        hosts.link("tracker", up=True)
    # the simulated time stood: from a step after the cut on, only the step waiting for the tracker's command
    # (sent again meanwhile)
    stood = {s["stamp"] for s in probe.since(t_cut + 0.3) if s["t"] <= t_up}
    assert len(stood) <= 1, stood
    at = max(s["stamp"] for s in probe.since(0.0) if s["t"] <= t_up)
    resumed = wait_for(running(lambda: next((s for s in probe.since(t_up) if s["stamp"] > at), None)), timeout=60.0,
                       what="the drive going on after the link returned")
    print(f"multihost: the drive stood {CUT_FOR:.1f} s at t = {at:.2f} s and went on {resumed['t'] - t_up:.2f} s "
          "after the link returned", file=sys.stderr)

    wait_for(running(report.exists), timeout=150.0, what="the scenario's end (the bridge's report)")
    time.sleep(0.2)
    r = json.loads(report.read_text())
    assert r["passed"] and r["reached_goal"] and not r["collision"] and not r["left_road"], r
    sim = subprocess.run([sys.executable, "-m", "cli.main", "sim", "--scenario", str(SCENARIO), "--report",
                          str(tmp_path / "sim.json"), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         check=False)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    assert drive_differences(json.loads((tmp_path / "sim.json").read_text()), r) == []
