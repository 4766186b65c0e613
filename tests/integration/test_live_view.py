"""Issue 37 acceptance with real processes: `fcp up --foxglove PORT` seen at once by a viewer as Lichtblick and
Foxglove Studio 1.x are one (@foxglove/ws-protocol's FoxgloveClient over `foxglove.websocket.v1`, in node:
viewer_client/) and by a `foxglove.sdk.v1` client (Python), and the run driven from the viewer: a policy switch
and a governor hand-over through the live server's services, its parameters, and bad requests answered with an
error while the run goes on.

The node packages are installed (`npm ci`, package-lock.json) into viewer_client/node_modules, git-ignored, on
first use and again whenever the lock file changes.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import json
import os
import queue
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import jsonschema
import pytest
import zenoh

from common import topics
from common.codec import decode, header_of
from common.messages import AdminEventMsg
from common.transport import ZenohSettings, open_session, query_status
from launch.procs import wait_run_ended
from services.recorder.log import read_log

pytestmark = pytest.mark.integration

ROOT = Path(__file__).parents[2]
CLIENT = Path(__file__).parent / "viewer_client"
sys.path.insert(0, str(ROOT / "tests" / "services" / "recorder"))
from foxglove_rules import protobuf_class

SCENARIO = ROOT / "scenarios" / "pedestrians.json"
WINDOW_CYCLES = 30  # cycles both clients see in full before anything is changed
TIMEOUT = 60.0  # [s] for one step on a loaded 2-core machine
TOPICS = {f"scene/ego/{w}" for w in ("route", "ego", "trajectory", "obstacles", "corridor", "path", "path_poses",
                                     "tf", "telemetry")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def npm_install() -> float:
    """`npm ci` into viewer_client/ unless node_modules already holds this lock file's packages; its time [s]."""
    npm = shutil.which("npm")
    assert npm and shutil.which("node"), "node and npm are needed (node ≥ 18): the viewer client runs in node"
    lock = hashlib.sha256((CLIENT / "package-lock.json").read_bytes()).hexdigest()
    marker = CLIENT / "node_modules" / ".fcp-lock-sha256"
    if marker.exists() and marker.read_text() == lock:
        return 0.0
    t0 = time.monotonic()
    proc = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--ignore-scripts"], cwd=CLIENT, capture_output=True,
                          text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    marker.write_text(lock)
    return time.monotonic() - t0


class JsViewer:
    """viewer_client/client.cjs in node: commands in on stdin, events out on stdout (JSON lines)."""

    def __init__(self, port: int, wait_for: Callable[..., object]):
        self.wait_for = wait_for
        self.proc = subprocess.Popen(["node", str(CLIENT / "client.cjs"), f"ws://127.0.0.1:{port}"], cwd=CLIENT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.events: list[dict] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.events.append(json.loads(line))

    def send(self, **cmd: object) -> None:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()

    def seen(self, ev: str, pred: Callable[[dict], bool] = lambda e: True) -> list[dict]:
        with self._lock:
            return [e for e in self.events if e["ev"] == ev and pred(e)]

    def next(self, ev: str, what: str, pred: Callable[[dict], bool] = lambda e: True) -> dict:
        if self.proc.poll() is not None:
            pytest.fail(f"the node client exited {self.proc.returncode}: {self.proc.stderr.read()}")
        return self.wait_for(lambda: self.seen(ev, pred)[-1:], timeout=TIMEOUT, what=what)[0]

    def call(self, service: str, call_id: int, **request: object) -> dict:
        self.send(op="call", service=service, id=call_id, **request)
        return self.next("response", f"the answer to {service} call {call_id}", lambda e: e["call"] == call_id)

    def report(self) -> dict:
        n = len(self.seen("report"))
        self.send(op="report")
        return self.wait_for(lambda: self.seen("report")[n:], timeout=TIMEOUT, what="the node client's report")[0]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.send(op="close")
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


class SdkViewer:
    """A `foxglove.sdk.v1` client (what the Foxglove app offers) on a thread of its own: every advertised channel
    subscribed, every message decoded from its schema (protobuf descriptor set, or JSON Schema); service calls."""

    def __init__(self, port: int, wait_for: Callable[..., object]):
        self.port, self.wait_for = port, wait_for
        self.stats: dict[str, dict] = {}
        self.corridors: list[dict] = []  # corridor entity metadata, in arrival order
        self.protocol = ""
        self._calls: dict[int, queue.Queue] = {}
        self._services: dict[str, int] = {}
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._ws = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(self._run(),), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        import websockets

        self._stop = asyncio.Event()
        decoders: dict[int, tuple[str, Callable[[bytes], object]]] = {}
        async with websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            self._ws, self.protocol = ws, ws.subprotocol
            stopping = asyncio.ensure_future(self._stop.wait())
            while not self._stop.is_set():
                recv = asyncio.ensure_future(ws.recv())
                done, _ = await asyncio.wait([recv, stopping], return_when=asyncio.FIRST_COMPLETED)
                if recv not in done:
                    recv.cancel()
                    break
                frame = recv.result()
                if isinstance(frame, str):
                    await self._on_text(ws, json.loads(frame), decoders)
                elif frame[0] == 1:  # message data: opcode, subscription id, log time, payload
                    (sub,) = struct.unpack_from("<I", frame, 1)
                    topic, decode_msg = decoders[sub]
                    self._on_message(topic, decode_msg, bytes(frame[13:]))
                elif frame[0] == 3:  # service call response: opcode, service id, call id, encoding length, ...
                    _, call, n = struct.unpack_from("<III", frame, 1)
                    self._calls[call].put(json.loads(bytes(frame[13 + n:])))

    async def _on_text(self, ws, op: dict, decoders: dict) -> None:
        if op["op"] == "advertise":
            for ch in op["channels"]:
                if ch["encoding"] == "protobuf":
                    cls = protobuf_class(ch["schemaName"], base64.b64decode(ch["schema"]))
                    decoders[ch["id"]] = (ch["topic"], cls.FromString)
                else:
                    validator = jsonschema.Draft202012Validator(json.loads(ch["schema"]))
                    decoders[ch["id"]] = (ch["topic"], lambda d, v=validator: v.validate(json.loads(d)))
                with self._lock:
                    self.stats[ch["topic"]] = {"messages": 0, "decoded": 0, "errors": 0, "times": []}
                sub = {"id": ch["id"], "channelId": ch["id"]}
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
        elif op["op"] == "advertiseServices":
            self._services.update({s["name"]: s["id"] for s in op["services"]})

    def _on_message(self, topic: str, decode_msg: Callable[[bytes], object], data: bytes) -> None:
        t = time.time()
        try:
            msg, ok = decode_msg(data), True
        except Exception:  # noqa: BLE001 — counted: the assertion names the topic
            msg, ok = None, False
        with self._lock:
            s = self.stats[topic]
            s["messages"] += 1
            s["decoded" if ok else "errors"] += 1
            s["times"].append(t)
            if ok and topic.endswith("/corridor"):
                self.corridors.append({m.key: m.value for m in msg.entities[0].metadata} | {"t": t})

    def snapshot(self) -> tuple[dict[str, dict], list[dict]]:
        """The per-topic counts and the corridors so far (copies)."""
        with self._lock:
            return {t: {**s, "times": list(s["times"])} for t, s in self.stats.items()}, list(self.corridors)

    def call(self, service: str, call_id: int, payload: bytes) -> queue.Queue:
        """Send a service call (json); the queue gets its answer."""
        self.wait_for(lambda: service in self._services, timeout=TIMEOUT, what=f"the service {service} advertised")
        self._calls[call_id] = queue.Queue()
        frame = struct.pack("<BIII", 2, self._services[service], call_id, 4) + b"json" + payload
        asyncio.run_coroutine_threadsafe(self._ws.send(frame), self._loop).result(10)
        return self._calls[call_id]

    def close(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=10)


class Bus:
    """The cycles of the run's own messages on Zenoh (what the stages publish), from their headers."""

    KEYS: ClassVar = {"frenet": topics.frenet_obstacles, "partition": topics.partition, "corridor": topics.corridor,
                      "path": topics.local_path}

    def __init__(self, endpoint: str):
        self.session = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
        self.got: dict[str, dict[int, float]] = {name: {} for name in self.KEYS}  # cycle → receipt time [s]
        self._lock = threading.Lock()
        self._subs = [self.session.declare_subscriber(key("ego"), self._on(name)) for name, key in self.KEYS.items()]

    def _on(self, name: str) -> Callable[[zenoh.Sample], None]:
        def on(sample: zenoh.Sample) -> None:
            header = header_of(sample.payload.to_bytes())
            if header is not None:
                with self._lock:
                    self.got[name].setdefault(int(header["cycle"]), time.time())

        return on

    def cycles(self, name: str) -> set[int]:
        with self._lock:
            return set(self.got[name])

    def newest(self, name: str) -> int:
        with self._lock:
            return max(self.got[name], default=-1)

    def received(self, name: str, cycles: set[int]) -> list[float]:
        """When the messages of `cycles` arrived [s]."""
        with self._lock:
            return sorted(t for c, t in self.got[name].items() if c in cycles)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def _status(endpoint: str, run_id: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "cli.main", "status", "--json", "--timeout", "3", "--connect", endpoint,
                          "--run-id", run_id], capture_output=True, text=True, cwd=ROOT, timeout=120, check=True)
    return json.loads(out.stdout)


def _dropped_corridors(bus: Bus, run_id: str) -> int:
    """Corridors the Path Optimizer skipped so far, superseded by a newer one before it took them (by design)."""
    [d] = query_status(bus.session, "ego", "optimizer", timeout=3.0, run_id=run_id)
    return d.dropped_by_key.get(topics.corridor("ego"), 0)


@pytest.mark.timeout(600)
def test_both_subprotocols_at_once_and_the_run_driven_from_the_viewer(tmp_path, wait_for):
    install_s = npm_install()
    port, endpoint = free_port(), f"tcp/127.0.0.1:{free_port()}"
    run_id = f"viewer-{uuid.uuid4().hex[:6]}"
    log = tmp_path / "L.mcap"
    up = subprocess.Popen([sys.executable, "-m", "cli.main", "up", "--scenario", str(SCENARIO), "--foxglove", str(port),
                           "--endpoint", endpoint, "--run-id", run_id, "--log-dir", str(tmp_path / "logs")],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(up.stdout), daemon=True).start()
    record = js = sdk = bus = None
    try:
        wait_for(lambda: any(f"ws://127.0.0.1:{port}" in ln for ln in lines) or up.poll() is not None,
                 timeout=120.0, what="fcp up and its live view's address")
        assert up.poll() is None and any("all services up" in ln for ln in lines), "".join(lines)
        record = subprocess.Popen([sys.executable, "-m", "cli.main", "record", str(log), "--connect", endpoint,
                                   "--run-id", run_id], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        bus = Bus(endpoint)
        js, sdk = JsViewer(port, wait_for), SdkViewer(port, wait_for)

        # 1. Both clients at once: every channel advertised, subscribed and decoded in both
        assert js.next("open", "the node client's handshake")["protocol"] == "foxglove.websocket.v1"
        info = js.next("serverInfo", "the server info")
        assert {"services", "parameters"} <= set(info["capabilities"]) and info["supportedEncodings"] == ["json"]
        services = {s["name"]: s for s in js.next("services", "the advertised services")["services"]}
        assert set(services) == {"swap_policy", "hand_over"}
        assert json.loads(services["swap_policy"]["request"]["schema"])["properties"]["policy"]["enum"] == [
            "cost", "risk", "hysteresis"]
        assert set(js.next("advertise", "the channels")["topics"]) == TOPICS
        wait_for(lambda: set(sdk.stats) == TOPICS, timeout=TIMEOUT, what="the Python client's subscriptions")
        wait_for(lambda: bus.cycles("corridor"), timeout=120.0, what="the first corridor")
        first = bus.newest("corridor")  # both clients subscribed to every channel before this cycle's successor
        end = first + 2 + WINDOW_CYCLES
        wait_for(lambda: bus.newest("path") > end + 2, timeout=TIMEOUT, what=f"cycle {end + 2}'s path")
        # the window's last messages on their way to the viewers (the Python one shares this process's GIL)
        wait_for(lambda: max((int(c["cycle"]) for c in sdk.snapshot()[1]), default=-1) > end, timeout=TIMEOUT,
                 what="the Python client's window", every=0.05)
        wait_for(lambda: min(max((int(c["cycle"]) for c in records), default=-1)
                             for records in (js.report()["records"][w] for w in ("corridor", "path"))) > end,
                 timeout=TIMEOUT, what="the node client's window", every=0.2)
        report = js.report()
        sdk_stats, sdk_corridors = sdk.snapshot()
        assert sdk.protocol == "foxglove.sdk.v1" and set(sdk_stats) == TOPICS
        window = set(range(first + 2, end + 1))
        js_cycles = {int(c["cycle"]) for c in report["records"]["corridor"]}
        sdk_cycles = {int(c["cycle"]) for c in sdk_corridors}
        js_paths = {int(p["cycle"]) for p in report["records"]["path"]}
        # every corridor and path the stages published in the window reached both viewers
        assert window & bus.cycles("corridor") <= js_cycles and window & bus.cycles("corridor") <= sdk_cycles
        assert window & bus.cycles("path") <= js_paths
        assert len(window & bus.cycles("corridor")) >= WINDOW_CYCLES * 0.8  # and the stages planned most cycles
        # Figures: every message in each client, and of the window's corridors and paths the delay from the stage's
        # publication (its receipt on the bus here) to the viewer's receipt, p50 and max [ms] (one clock)
        def delays(records: list[dict], what: str, scale: float) -> str:
            on_bus = dict(zip(sorted(window & bus.cycles(what)), bus.received(what, window), strict=True))
            ms = sorted(1e3 * (r["t"] / scale - on_bus[int(r["cycle"])]) for r in records if int(r["cycle"]) in on_bus)
            return f"{ms[len(ms) // 2]:.0f}/{ms[-1]:.0f} ms"

        bus_t = bus.received("corridor", window)
        published = (len(bus_t) - 1) / (bus_t[-1] - bus_t[0])
        for topic in sorted(TOPICS):
            j, s = report["topics"][topic], sdk_stats[topic]
            assert j["messages"] > 0 and j["errors"] == 0 and j["decoded"] == j["messages"], (topic, j)
            assert s["messages"] > 0 and s["errors"] == 0 and s["decoded"] == s["messages"], (topic, s)
        print(f"\nnpm ci {install_s:.1f} s; window: cycles {first + 2}..{end}, {len(bus_t)} corridors published at "
              f"{published:.1f} Hz, every one and every path received by both clients; messages decoded (all of each "
              "topic's): node client (foxglove.websocket.v1) | Python client (foxglove.sdk.v1)")
        for topic in sorted(TOPICS):
            print(f"  {topic:22s} {report['topics'][topic]['decoded']:5d} | {sdk_stats[topic]['decoded']:5d}")
        print(f"  publication → viewer, p50/max: corridor {delays(report['records']['corridor'], 'corridor', 1e3)} | "
              f"{delays(sdk_corridors, 'corridor', 1.0)}; path {delays(report['records']['path'], 'path', 1e3)}")

        # 2. Parameters: the run, the governor that decides, its policy and epoch
        js.send(op="get", id="before")
        params = {p["name"]: p["value"] for p in js.next("parameters", "the parameters", lambda e: e["id"] == "before")
                  ["parameters"]}
        first_gov = params["decision.governor"]
        assert params["run_id"] == run_id and params["decision.policy"] == "cost" and params["decision.epoch"] == 1
        assert params["decision.instances"] == [f"{first_gov}: active, cost, epoch 1"]
        js.send(op="subscribeParameters", names=list(params))

        # 3. swap_policy risk from the Lichtblick-style client: risk from the next cycle, no cycle lost
        dropped_before = _dropped_corridors(bus, run_id)
        newest_partition = bus.newest("partition")
        answer = js.call("swap_policy", 1, request={"policy": "risk"})["data"]
        decided_before = bus.newest("partition")  # every partition decided before the answer arrived is at most this
        assert answer["ok"] and answer["text"] == f"decision {first_gov} (active, epoch 1): cost → risk", answer
        pushed = js.next("parameters", "the pushed parameter update",
                         lambda e: e["id"] is None and any(p["name"] == "decision.policy" and p["value"] == "risk"
                                                           for p in e["parameters"]))
        assert pushed
        js.send(op="get", id="after")
        after = {p["name"]: p["value"] for p in js.next("parameters", "the parameters after the switch",
                                                        lambda e: e["id"] == "after")["parameters"]}
        assert (after["decision.policy"], after["decision.governor"], after["decision.epoch"]) == ("risk", first_gov, 1)
        status = _status(endpoint, run_id)["services"]["decision"]
        assert (status["policy"], status["role"], status["instance"]) == ("risk", "active", first_gov)
        switch_end = decided_before + 1 + WINDOW_CYCLES // 2
        wait_for(lambda: bus.newest("path") > switch_end + 2, timeout=TIMEOUT, what="the cycles after the switch")
        time.sleep(0.5)
        corridors = {int(c["cycle"]): c for c in js.report()["records"]["corridor"]}
        later = [c for c in range(decided_before + 2, switch_end + 1) if c in corridors]
        assert len(later) >= WINDOW_CYCLES // 3
        assert all(corridors[c]["policy"] == "risk" for c in later), {c: corridors[c]["policy"] for c in later}
        assert all(corridors[c]["policy"] == "cost" for c in corridors if c <= newest_partition)
        scenes = bus.cycles("frenet") & set(range(newest_partition - 10, switch_end + 1))
        without_corridor = sorted(scenes - bus.cycles("corridor"))
        without_path = sorted((scenes & bus.cycles("corridor")) - bus.cycles("path"))
        dropped = _dropped_corridors(bus, run_id) - dropped_before
        print(f"swap_policy: partitions up to cycle {decided_before} decided before the answer, every corridor from "
              f"cycle {decided_before + 2} risk ({len(later)} seen); {len(scenes)} scenes around it, "
              f"{len(without_corridor)} without a corridor, {len(without_path)} without a path "
              f"({dropped} corridors the optimizer skipped as superseded meanwhile)")
        # no cycle lost to the switch: a scene without a path is one whose corridor the optimizer skipped for a
        # newer one, by design on a loaded machine (services/optimizer/cycle.py Backlog), counted as dropped
        assert without_corridor == [] and len(without_path) <= dropped

        # 4. hand_over hysteresis; a second one meanwhile (from the other client) is refused at once
        js.send(op="call", service="hand_over", id=2, request={"policy": "hysteresis"})
        js.next("status", "the hand-over's first step", lambda e: "the supervisor started governor" in e["message"])
        t0 = time.monotonic()
        busy = sdk.call("hand_over", 7, json.dumps({"policy": "cost"}).encode()).get(timeout=TIMEOUT)
        assert not busy["ok"] and busy["error"].startswith("refused: hand_over hysteresis is running"), busy
        assert time.monotonic() - t0 < 5.0  # refused at once, not after the running hand-over
        refused_s = time.monotonic() - t0
        handed = js.next("response", "the hand-over's answer", lambda e: e["call"] == 2)["data"]
        assert handed["ok"], handed
        new = handed["result"]["new"]
        assert handed["result"]["old"]["instance"] == first_gov and handed["result"]["old_stopped"] == "shutdown"
        assert new["supervised"] and new["policy"] == "hysteresis" and new["epoch"] == 2
        assert handed["text"] == (f"decision: {first_gov} (risk) → {new['instance']} (hysteresis, epoch 2); "
                                  "old governor: shutdown")
        print(f"hand_over: {new['instance']} governed {handed['result']['take_over_s']} s after the supervisor started "
              f"it; the second hand_over refused in {refused_s:.2f} s")
        js.send(op="get", id="handed")
        handed_params = {p["name"]: p["value"] for p in js.next("parameters", "the parameters after the hand-over",
                                                                lambda e: e["id"] == "handed")["parameters"]}
        assert handed_params["decision.instances"] == [f"{new['instance']}: active, hysteresis, epoch 2"]
        decision = [i for i in _status(endpoint, run_id)["instances"] if i["service"] == "decision"]
        governing = [(i["instance"], i["role"], i["policy"]) for i in decision]
        assert governing == [(new["instance"], "active", "hysteresis")]

        # 5. Bad requests answer with an error; the run goes on
        for call_id, request in ((3, {"request": {"policy": "greedy"}}), (4, {"raw": "{not json"}),
                                 (5, {"request": {"policy": "risk", "now": True}})):
            bad = js.call("swap_policy", call_id, **request)["data"]
            assert not bad["ok"] and bad["error"], bad
        assert "unknown policy 'greedy'" in js.seen("response", lambda e: e["call"] == 3)[0]["data"]["error"]
        assert js.seen("status", lambda e: e["level"] == 2 and "malformed request" in e["message"])
        going = bus.newest("path")
        wait_for(lambda: bus.newest("path") > going + 5, timeout=TIMEOUT, what="paths after the bad requests")
        assert _status(endpoint, run_id)["services"]["decision"]["policy"] == "hysteresis"  # nothing changed
    finally:
        for viewer in (js, sdk):
            if viewer is not None:
                viewer.close()
        if bus is not None:
            bus.close()
        os.killpg(up.pid, signal.SIGINT)
        try:
            up.wait(timeout=60)
        finally:
            if up.poll() is None:
                os.killpg(up.pid, signal.SIGKILL)
        if record is not None:
            record.send_signal(signal.SIGINT)
            record.wait(timeout=60)
    assert up.returncode == 0, "".join(lines)
    assert wait_run_ended(run_id, 30.0) == [], "processes of the run outlived it (the replacement governor included)"

    # 6. The MCAP log holds the viewer's calls beside the governors' own events, with the run id
    messages = read_log(log).messages
    events = [decode(m.data, AdminEventMsg) for m in messages if m.topic.endswith("/events")]
    viewer = [(e.event, e.detail["ok"]) for e in events if e.service == "recorder"]
    assert viewer == [("swap_policy", "true"), ("hand_over", "false"), ("hand_over", "true"),
                      ("swap_policy", "false"), ("swap_policy", "false"), ("swap_policy", "false")], viewer
    assert all(e.header.run == run_id for e in events)
    governors = [(e.event, e.detail.get("new") or e.detail.get("policy")) for e in events if e.service == "decision"]
    assert ("policy", "risk") in governors and ("take_over", "hysteresis") in governors
    assert ("shutdown", "risk") in governors
