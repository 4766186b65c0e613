"""Recorder node over real Zenoh: every message recorded, the file finished on SIGTERM (CRCs,
schemas, validation), recovered after SIGKILL but for the last ≤ 1 s."""

import asyncio
import base64
import json
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import msgpack
import pytest
import websockets
from mcap.reader import make_reader

from common import topics
from common.codec import decode
from common.messages import CommandMsg, DiagnosticsMsg, Header, LocalPathMsg, message_for_key
from common.transport import query_admin
from services.recorder.core import REJECTED_PREFIX, wire_jsonable
from services.recorder.log import read_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from foxglove_rules import decode_log, protobuf_class
from node_helpers import TIMEOUT, Harness, Node, scenario_inputs

pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _command(cycle: int) -> CommandMsg:
    return CommandMsg(header=Header.for_cycle(cycle), speed=1.0, accel=0.1, steer=0.01 * (cycle % 7), stop=False,
                      reason="", path_cycle=cycle)


def _recorded(h: Harness) -> dict:
    for reply in query_admin(h.rt.session, topics.admin(h.ns, "recorder", "recorded"), timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


def _drain(node: Node) -> list[str]:
    out = []
    while not node._lines.empty():
        out.append(node._lines.get())
    return out


def _stop(node: Node, sig: int) -> int:
    node.proc.send_signal(sig)
    try:
        return node.proc.wait(timeout=15)
    finally:
        if node.proc.poll() is None:
            node.proc.kill()


def test_every_message_recorded_and_the_file_validates(zenoh_settings, wait_for, tmp_path):
    out = tmp_path / "L.mcap"
    ns = zenoh_settings.namespace
    inp = scenario_inputs(cycle=5)
    h = Harness(zenoh_settings)
    node = Node("recorder", zenoh_settings, str(out))
    try:
        h.start(node, wait_for=wait_for)
        cmd_key, path_key = topics.command(ns), topics.local_path(ns)
        path = LocalPathMsg.from_result(inp.expected.result, Header.for_cycle(5), None, "g", 1)
        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.put(topics.objects(ns), inp.objects, wait_for)
        h.put(path_key, path, wait_for)
        sent = [h.rt.publisher(cmd_key, CommandMsg).put(_command(i)) for i in range(400)]  # a burst: a queue
        h.rt.session.put(topics.corridor(ns), b"\x93not a corridor")  # malformed: kept aside, counted
        h.rt.publish_diagnostics()  # the harness's own Diagnostics, also recorded
        wait_for(lambda: _recorded(h).get("recorded", {}).get(cmd_key) == 400, timeout=TIMEOUT,
                 what="400 commands recorded")
        assert _recorded(h)["rejected"] == {topics.corridor(ns): 1}
        assert _stop(node, signal.SIGTERM) == 0
    finally:
        node.stop()
        h.close()
    lines = []
    wait_for(lambda: lines.extend(_drain(node)) or any(ln.startswith("recorded 4") for ln in lines), timeout=TIMEOUT,
             what="the recorder's summary line")

    # The finished file: summary, indexes and chunk CRCs, read by mcap's own reader.
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 400
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        topics_seen, schemas = {}, {}
        for schema, channel, message in reader.iter_messages():
            topics_seen.setdefault(channel.topic, []).append(message)
            if schema is not None and schema.encoding == "jsonschema":
                if schema.id not in schemas:
                    data = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(data)
                    schemas[schema.id] = jsonschema.Draft202012Validator(data)
                obj = (json.loads(message.data) if channel.message_encoding == "json"
                       else wire_jsonable(msgpack.unpackb(message.data, raw=False)))
                schemas[schema.id].validate(obj)  # every message against its channel's schema
    # One channel per key, msgpack, the model's schema; the sequence and stamps as published.
    assert [m.sequence for m in topics_seen[cmd_key]] == [m.header.seq for m in sent]
    assert [m.publish_time for m in topics_seen[cmd_key]] == [m.header.stamp_ns for m in sent]
    assert all(m.log_time >= m.publish_time for m in topics_seen[cmd_key])
    assert [decode(m.data, CommandMsg) for m in topics_seen[cmd_key]] == sent
    assert len(topics_seen[path_key]) == 1 and topics_seen[REJECTED_PREFIX + topics.corridor(ns)][0].data.startswith(
        b"\x93not")
    diag = topics.diag(ns, "harness")
    assert message_for_key(diag) is DiagnosticsMsg and decode(topics_seen[diag][0].data, DiagnosticsMsg).published > 400
    assert {f"scene/{ns}/{w}" for w in ("route", "tf", "ego", "path", "telemetry")} <= set(topics_seen)
    # the viewer channels decode as Foxglove decodes them (protobuf via the FileDescriptorSet, json rules)
    counts = decode_log(out)
    assert all(counts[f"scene/{ns}/{w}"]["decoded"] >= 1 for w in ("route", "tf", "ego", "path", "telemetry"))


def test_sigkill_loses_at_most_the_last_second(zenoh_settings, wait_for, tmp_path):
    out = tmp_path / "killed.mcap"
    ns = zenoh_settings.namespace
    h = Harness(zenoh_settings)
    node = Node("recorder", zenoh_settings, str(out))
    key = topics.command(ns)
    try:
        h.start(node, wait_for=wait_for)
        pub = h.rt.publisher(key, CommandMsg)
        wait_for(lambda: pub.matched, timeout=TIMEOUT, what="the recorder's subscription")
        sent = [pub.put(_command(i)) for i in range(100)]
        wait_for(lambda: _recorded(h).get("recorded", {}).get(key) == 100, timeout=TIMEOUT, what="100 recorded")
        t_end = time.monotonic() + 1.6  # keep publishing at ~100 Hz for longer than the loss bound
        while time.monotonic() < t_end:
            sent.append(pub.put(_command(len(sent))))
            time.sleep(0.01)
        killed_ns = time.time_ns()
        node.proc.send_signal(signal.SIGKILL)
        node.proc.wait(timeout=10)
    finally:
        node.stop()
        h.close()
    log = read_log(out)
    assert not log.complete  # no summary: recovered by reading the records up to the torn end
    got = [decode(m.data, CommandMsg) for m in log.on(key)]
    seqs = [m.header.seq for m in got]
    assert seqs == list(range(len(seqs)))  # what survives is a gap-free prefix
    lost = sent[len(got):]
    assert len(got) >= 100
    assert all(m.header.stamp_ns > killed_ns - 1_000_000_000 for m in lost), \
        f"lost messages older than 1 s: {(killed_ns - lost[0].header.stamp_ns) / 1e9:.2f} s before the kill"


async def _live_client(port: int, topics_wanted: set[str], timeout: float) -> dict[str, list]:
    """A Foxglove WebSocket client (subprotocol foxglove.sdk.v1): the advertised channels of
    `topics_wanted`, subscribed, until each has sent a message; {topic: [channel, payload, ...]}."""
    deadline = asyncio.get_running_loop().time() + timeout
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels, by_sub, got = {}, {}, {}
        while set(got) < topics_wanted:
            left = deadline - asyncio.get_running_loop().time()
            assert left > 0, f"advertised {sorted(channels)}, messages on {sorted(got)}"
            frame = await asyncio.wait_for(ws.recv(), left)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        if ch["topic"] in topics_wanted and ch["topic"] not in channels:
                            sub = len(by_sub) + 1
                            channels[ch["topic"]], by_sub[sub] = ch, ch["topic"]
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
            elif frame[0] == 1:  # message data: opcode, subscription id u32, log time u64, payload
                (sub,) = struct.unpack_from("<I", frame, 1)
                topic = by_sub[sub]
                got.setdefault(topic, [channels[topic]]).append(bytes(frame[13:]))
        return got


def test_live_view_serves_scene_and_telemetry_over_the_foxglove_protocol(zenoh_settings, wait_for):
    ns = zenoh_settings.namespace
    port = free_port()
    inp = scenario_inputs(cycle=5)
    h = Harness(zenoh_settings)
    node = Node("recorder", zenoh_settings, "--foxglove", str(port))  # live only, no file
    try:
        h.start(node, wait_for=wait_for)
        h.put(topics.reference(ns), inp.route, wait_for)
        h.put(topics.vehicle_state(ns), inp.state, wait_for)
        h.put(topics.local_path(ns), LocalPathMsg.from_result(inp.expected.result, Header.for_cycle(5), None, "g", 1),
              wait_for)
        wanted = {f"scene/{ns}/{w}" for w in ("route", "tf", "ego", "path", "telemetry")}
        got = asyncio.run(_live_client(port, wanted, timeout=20.0))
        assert _stop(node, signal.SIGTERM) == 0
    finally:
        node.stop()
        h.close()
    for topic, (ch, *payloads) in got.items():  # each decodes with the schema the server advertised
        if ch["encoding"] == "protobuf":
            assert ch["schemaEncoding"] == "protobuf"
            cls = protobuf_class(ch["schemaName"], base64.b64decode(ch["schema"]))
            for data in payloads:
                cls.FromString(data)
        else:
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", topic
            for data in payloads:
                jsonschema.validate(json.loads(data), json.loads(ch["schema"]))
    assert got[f"scene/{ns}/route"][0]["schemaName"] == "foxglove.SceneUpdate"
    assert json.loads(got[f"scene/{ns}/telemetry"][1])["cycle"] == 5


def test_a_taken_live_view_port_is_one_line_and_exit_2(zenoh_settings):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "services.recorder", "--connect", zenoh_settings.connect[0],
                               "--namespace", zenoh_settings.namespace, "--foxglove", str(port)],
                              capture_output=True, text=True, timeout=TIMEOUT, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [f"fcp service recorder: error: --foxglove {port}: Address already in use"]
