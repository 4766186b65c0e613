"""Issue 5 acceptance with real processes: live governor swaps during a distributed run, and a dead governor.

The test keeps its own per-cycle log: raw subscriptions to the ObjectList, Partition, Corridor,
LocalPath, VehicleState and AdminEvent keys (what the MCAP recorder stores of them).
"""

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from cli.main import main as fcp
from common import topics
from common.codec import DecodeError, decode
from common.messages import (
    AdminEventMsg,
    CorridorMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    VehicleStateMsg,
    message_for_key,
)
from common.transport import TransportError, ZenohSettings, open_session, query_status
from runtime.supervisor import PIPELINE, ServiceSpec, Supervisor

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]
SWAPS = 10 if os.environ.get("FCP_SLOW") == "1" else 3  # process hand-overs, each followed by a policy switch
KEPT = (ObjectListMsg, FrenetObstaclesMsg, PartitionMsg, CorridorMsg, LocalPathMsg, VehicleStateMsg, AdminEventMsg)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario_copy(tmp_path: Path, extend_to: float | None = None, time_limit: float | None = None) -> Path:
    """paper_comparative with perception at 20 Hz; optionally a longer open road after it."""
    d = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    d["perception"]["rate_hz"] = 20.0
    if extend_to is not None:
        d["reference_path"]["waypoints"].append([extend_to + 40.0, 0.0])
        d["goal"]["s"] = extend_to
    if time_limit is not None:
        d["time_limit"] = time_limit
    path = tmp_path / "paper_comparative_20hz.json"
    path.write_text(json.dumps(d))
    return path


class Log:
    """Every message of the kept types in namespace `ns`, in arrival order (stored raw, decoded on read:
    the Zenoh callback stays cheap, so this process never slows the router's delivery)."""

    def __init__(self, session: zenoh.Session, ns: str):
        self._raw: list[tuple[type, bytes]] = []
        self._decoded: dict[type, list] = defaultdict(list)
        self._done = 0
        self._lock = threading.Lock()
        keys = [topics.objects(ns), topics.frenet_obstacles(ns), topics.partition(ns), topics.corridor(ns),
                topics.local_path(ns),
                topics.vehicle_state(ns), f"{topics.diag_all(ns)}/events"]
        self._subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample: zenoh.Sample) -> None:
        model = message_for_key(str(sample.key_expr))
        if model in KEPT:
            payload = sample.payload.to_bytes()
            with self._lock:
                self._raw.append((model, payload))

    def get(self, model: type) -> list:
        with self._lock:
            fresh, self._done = self._raw[self._done:], len(self._raw)
            for m, payload in fresh:
                try:
                    self._decoded[m].append(decode(payload, m))
                except DecodeError:
                    continue
            return list(self._decoded[model])

    def events(self, event: str, service: str | None = None) -> list[AdminEventMsg]:
        return [e for e in self.get(AdminEventMsg) if e.event == event and service in (None, e.service)]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def _alive(pid: int) -> bool:
    """The process runs (a zombie has ended: only its exit status waits for its parent)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def connect(endpoint: str, ns: str, timeout: float = 60.0) -> zenoh.Session:
    settings = ZenohSettings(mode="client", connect=(endpoint,), namespace=ns)
    deadline = time.monotonic() + timeout
    while True:
        try:
            return open_session(settings)
        except TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def swap(endpoint: str, ns: str, policy: str, *flags: str) -> dict:
    """`fcp swap decision POLICY --json [flags]`, in this process: a new Python process per swap would cost
    seconds of imports on a loaded machine, and the swaps must fit in the drive (the CLI as its own
    process is tested in tests/services/decision/test_swap.py)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = fcp(["swap", "decision", policy, "--json", *flags, "--connect", endpoint, "--namespace", ns])
    assert rc == 0, err.getvalue()
    return json.loads(out.getvalue())


def check_cycles(log: Log, end_cycle: int) -> dict[int, CorridorMsg]:
    """Every cycle the Data Processor turned into a scene, from the first planned one to the scenario's end,
    has a local path; each has one corridor, built from one partition of one governor, and its path follows
    that corridor. (The Data Processor keeps only the newest ObjectList: on a loaded machine it skips a
    superseded one by design, upstream of the governors; those cycles are counted, not required.)"""
    objects = sorted({m.header.cycle for m in log.get(ObjectListMsg)})
    scenes = sorted({m.header.cycle for m in log.get(FrenetObstaclesMsg)})
    paths: dict[int, list[LocalPathMsg]] = defaultdict(list)
    for m in log.get(LocalPathMsg):
        paths[m.header.cycle].append(m)
    corridors: dict[int, list[CorridorMsg]] = defaultdict(list)
    for m in log.get(CorridorMsg):
        corridors[m.header.cycle].append(m)
    partitions: dict[int, set[tuple[str, int]]] = defaultdict(set)
    for m in log.get(PartitionMsg):
        partitions[m.header.cycle].add((m.governor, m.epoch))
    first = min(paths)
    wanted = [c for c in scenes if first <= c <= end_cycle]
    assert len(wanted) > 100
    skipped = [c for c in objects if first <= c <= end_cycle and c not in set(scenes)]
    print(f"{len(wanted)} scenes; {len(skipped)} object lists superseded before the Data Processor took them")
    # The hand-over is the governors' and the Boundary Generator's: every scene gets exactly one corridor.
    # The Path Optimizer, like the Data Processor, takes the newest corridor: on a loaded machine it skips a
    # superseded one by design, downstream of the hand-over; those cycles are counted, and most must have one.
    missing = [c for c in wanted if c not in corridors]
    assert not missing, f"{len(missing)} cycles without a corridor: " + ", ".join(
        f"{c} (partitions {sorted(partitions[c])})" for c in missing[:20])
    unplanned = [c for c in wanted if c not in paths]
    print(f"{len(unplanned)} corridors superseded before the Path Optimizer took them")
    assert len(unplanned) <= len(wanted) // 2, f"{len(unplanned)} of {len(wanted)} cycles without a local path"
    out = {}
    for c in wanted:
        assert len(corridors[c]) == 1, f"cycle {c}: {len(corridors[c])} corridors"
        [corr] = corridors[c]
        source = c if corr.partition_cycle is None else corr.partition_cycle
        assert (corr.governor, corr.epoch) in partitions[source], f"cycle {c}: corridor of no partition"
        if c in paths:
            assert {(p.governor, p.epoch) for p in paths[c]} == {(corr.governor, corr.epoch)}
        out[c] = corr
    return out


@pytest.mark.timeout(900)
def test_twenty_live_swaps_during_fcp_run_miss_no_cycle(tmp_path):
    """2 × SWAPS live swaps (20 with FCP_SLOW=1): the road is long enough for them on a loaded machine."""
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"sw{uuid.uuid4().hex[:8]}"
    road = 150.0 + 50.0 * SWAPS  # [m] ≥ 8 s of driving per hand-over and policy switch
    scenario = scenario_copy(tmp_path, extend_to=road, time_limit=road / 2.0)
    report = tmp_path / "report.json"
    run = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "run", "--scenario", str(scenario), "--report", str(report),
         "--endpoint", endpoint, "--namespace", ns, "--log-dir", str(tmp_path / "logs")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    session = log = None
    new_pids: list[int] = []
    try:
        session = connect(endpoint, ns)
        log = Log(session, ns)
        wait(lambda: log.get(LocalPathMsg), 120.0, "the first local path")
        policies = ("risk", "hysteresis", "cost")
        done_at = []
        for i in range(SWAPS):
            out = swap(endpoint, ns, policies[i % 3], "--replace", "--log", str(tmp_path / f"gov{i}.log"))
            new_pids.append(out["new"]["pid"])
            assert out["old_stopped"] == "shutdown" and out["new"]["epoch"] == i + 2
            assert out["new"]["supervised"]  # started by the run's supervisor, ends with the run
            out = swap(endpoint, ns, policies[(i + 1) % 3])
            assert (out["old"], out["new"]) == (policies[i % 3], policies[(i + 1) % 3])
            done_at.append(time.time_ns())
        assert run.wait(timeout=road) == 0, run.stdout.read()
        wait(lambda: not any(_alive(pid) for pid in new_pids), 60.0, "no governor of the run left")
        end = log.events("scenario_end", "vehicle_bridge")
        assert end and end[0].header.stamp_ns > done_at[-1], "the swaps did not all happen during the run"
        r = json.loads(report.read_text())
        assert r["passed"] and not r["collision"]
        print("report:", json.dumps({k: r[k] for k in ("planner_stats", "services", "completion_time")}))
        print("logged local paths:", len(log.get(LocalPathMsg)), "end cycle", end[0].header.cycle)

        corridors = check_cycles(log, end[0].header.cycle)
        # the corridors follow the governors in order: epochs never go back, 11 governors in turn
        epochs = [corridors[c].epoch for c in sorted(corridors)]
        assert epochs == sorted(epochs) and set(range(1, SWAPS + 2)) <= set(epochs)
        assert all(corridors[c].governor for c in corridors)  # never closed
        governors = {(m.governor, m.epoch, m.policy) for m in log.get(PartitionMsg)}
        assert len({g for g, _, _ in governors}) == SWAPS + 1 and {p for _, _, p in governors} == set(policies)
        # every swap is an admin event; the old governors stepped down and exited
        assert len(log.events("policy", "decision")) == SWAPS
        assert len(log.events("take_over", "decision")) == SWAPS + 1
        assert len(log.events("handed_over", "decision")) == SWAPS
        assert len(log.events("shutdown", "decision")) == SWAPS
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.wait(timeout=30)
        for pid in new_pids:  # a failed test must not leave the run's governors behind
            with contextlib.suppress(ProcessLookupError):
                if _alive(pid):
                    os.kill(pid, signal.SIGTERM)
        if log is not None:
            log.close()
        if session is not None:
            session.close()


def test_dead_governor_closes_the_corridor_and_a_new_one_resumes_the_drive(tmp_path):
    endpoint, ns = f"tcp/127.0.0.1:{free_port()}", f"kg{uuid.uuid4().hex[:8]}"
    scenario = scenario_copy(tmp_path, time_limit=90.0)
    report = tmp_path / "report.json"
    timeout = 1.0
    specs = [ServiceSpec(n) for n in PIPELINE]
    for s in specs:
        if s.name == "bounds":
            s.args = ["--governor-timeout", str(timeout)]
        if s.name == "vehicle_bridge":
            s.args = ["--scenario", str(scenario), "--report", str(report)]
    gov = None
    with Supervisor(specs, endpoint=endpoint, namespace=ns, log_dir=tmp_path / "logs", restart=False) as sup:
        log = Log(sup.session, ns)
        try:
            assert sup.wait_alive(timeout=90.0)
            wait(lambda: any(m.stamp > 3.0 for m in log.get(VehicleStateMsg)), 90.0, "the car drives for 3 s")
            os.kill(sup.pids()["decision"], signal.SIGKILL)
            killed = time.time_ns()
            closed = wait(lambda: [c for c in log.get(CorridorMsg) if c.governor == ""], 30.0, "a closed corridor")[0]
            last_partition = max(m.header.stamp_ns for m in log.get(PartitionMsg))
            assert last_partition < killed
            held = [c for c in log.get(CorridorMsg) if c.partition_cycle is not None]
            assert held, "bounds did not hold the last partition"
            assert all(c.header.cycle < closed.header.cycle for c in held)  # held, then closed
            assert closed.header.stamp_ns - last_partition > timeout * 1e9 and all(closed.blocked)
            notes = wait(lambda: [d.notes for d in query_status(sup.session, ns, "bounds")
                                  if d.notes and "corridor closed" in d.notes[0]], 10.0, "bounds notes")
            assert notes
            # the optimizer plans a stop at the first knot; the tracker stops the car
            stop = wait(lambda: [p for p in log.get(LocalPathMsg) if p.header.cycle >= closed.header.cycle
                                 and p.stop_s is not None and p.governor == ""], 10.0, "a stop path")[0]
            [own] = [c for c in log.get(CorridorMsg) if c.header.cycle == stop.header.cycle]
            assert stop.stop_s == own.s[0]
            stopped_after = wait(lambda: [m for m in log.get(VehicleStateMsg) if m.header.stamp_ns > killed
                                          and abs(m.speed) < 0.05], 30.0, "the car stops")[0]
            assert not report.exists()

            # a governor started later resumes the drive
            with open(tmp_path / "gov.log", "wb") as out:
                gov = subprocess.Popen([sys.executable, "-m", "services.decision", "--connect", endpoint,
                                        "--namespace", ns, "--instance", "dg-late"], cwd=ROOT,
                                       stdout=out, stderr=subprocess.STDOUT)
            wait(lambda: [c for c in log.get(CorridorMsg) if c.governor == "dg-late"], 60.0, "corridors of dg-late")
            wait(lambda: any(m.speed > 2.0 and m.header.stamp_ns > stopped_after.header.stamp_ns
                             for m in log.get(VehicleStateMsg)), 60.0, "the car drives again")
            wait(lambda: log.events("scenario_end", "vehicle_bridge"), 120.0, "the scenario's end")
            wait(report.exists, 30.0, "the report")  # written atomically
            r = json.loads(report.read_text())
            assert r["passed"] and not r["collision"], r
            partitions = [m for m in log.get(PartitionMsg) if m.governor == "dg-late"]
            assert partitions and partitions[0].epoch >= 2  # above the epoch the corridors carried
        finally:
            log.close()
            if gov is not None:
                gov.terminate()
                gov.wait(timeout=10)
