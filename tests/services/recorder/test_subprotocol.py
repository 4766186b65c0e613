"""Both Foxglove subprotocols on the live view's port: the handshake translation, and two real clients at once."""

import asyncio
import json
import socket
import struct

import pytest
import websockets

from services.recorder.core import ChannelSpec, Entry, SchemaSpec
from services.recorder.live import LiveView
from services.recorder.subprotocol import LEGACY, SDK, offered, rewrite_request, rewrite_response

HEAD = (b"GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n%s\r\n")


def _head(*protocol_lines: bytes) -> bytes:
    return HEAD % b"".join(line + b"\r\n" for line in protocol_lines)


def test_a_legacy_handshake_is_offered_to_the_sdk_under_its_name_and_answered_under_the_old_one():
    req = rewrite_request(_head(b"Sec-WebSocket-Protocol: foxglove.websocket.v1"))
    assert req.legacy and offered(req.head) == [SDK]
    assert req.head.count(b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==") == 1 and req.head.endswith(b"\r\n\r\n")
    assert req.head.replace(b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n", b"") == _head()
    answer = (b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              b"Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n")
    back = rewrite_response(answer)
    assert offered(back) == [LEGACY] and back.replace(b"Sec-WebSocket-Protocol: foxglove.websocket.v1",
                                                       b"sec-websocket-protocol: foxglove.sdk.v1") == answer


@pytest.mark.parametrize("lines, legacy", [
    ((b"sec-websocket-protocol: foxglove.websocket.v1, x",), True),  # any case, with another protocol beside
    ((b"Sec-WebSocket-Protocol: x", b"Sec-WebSocket-Protocol: foxglove.websocket.v1"), True),  # split headers
    ((b"Sec-WebSocket-Protocol: foxglove.websocket.v1, foxglove.sdk.v1",), False),  # the SDK's own: as sent
    ((b"Sec-WebSocket-Protocol: foxglove.sdk.v1",), False),
    ((b"Sec-WebSocket-Protocol: mqtt",), False),  # neither: as sent, for the SDK to refuse
    ((), False),
])
def test_only_a_handshake_without_the_sdks_name_is_translated(lines, legacy):
    head = _head(*lines)
    req = rewrite_request(head)
    assert req.legacy is legacy
    assert offered(req.head) == ([SDK] if legacy else offered(head))
    if not legacy:
        assert req.head == head


def test_an_answer_other_than_101_is_passed_unchanged():
    refusal = b"HTTP/1.1 400 Bad Request\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    assert rewrite_response(refusal) == refusal


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _client(port: int, protocols: list[str], topics: int, messages: int) -> dict:
    """Connect offering `protocols`; subscribe to every channel; the subprotocol the server chose, the server
    info, the advertised channels and the first `messages` payloads."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=protocols, max_size=None) as ws:
        out: dict = {"protocol": ws.subprotocol, "channels": {}, "payloads": []}
        while len(out["payloads"]) < messages:
            frame = await asyncio.wait_for(ws.recv(), 10.0)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "serverInfo":
                    out["info"] = op
                elif op["op"] == "advertise":
                    for ch in op["channels"]:
                        out["channels"][ch["topic"]] = ch
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": ch["id"], "channelId": ch["id"]}]}))
                    if len(out["channels"]) == topics:
                        out["subscribed"] = True
            elif frame[0] == 1:
                (sub,) = struct.unpack_from("<I", frame, 1)
                out["payloads"].append((sub, bytes(frame[13:])))
        return out


def test_clients_of_both_subprotocols_at_once_see_the_same_channels_and_messages():
    live = LiveView("127.0.0.1", 0)
    spec = ChannelSpec("scene/t/telemetry", "json", SchemaSpec("fcp.T", "jsonschema", b'{"type":"object"}'))
    live.advertise(spec)
    stop = asyncio.Event()

    async def feed() -> None:
        i = 0
        while not stop.is_set():
            live.log(Entry(spec, 1_000 + i, 1_000 + i, 0, json.dumps({"i": i}).encode()))
            i += 1
            await asyncio.sleep(0.01)

    async def both() -> tuple[dict, dict]:
        task = asyncio.ensure_future(feed())
        try:
            return tuple(await asyncio.gather(_client(live.port, [LEGACY], 1, 20), _client(live.port, [SDK], 1, 20)))
        finally:
            stop.set()
            await task

    try:
        legacy, sdk = asyncio.run(both())
        with pytest.raises(websockets.InvalidStatus) as refused:  # neither name: refused, as by the SDK itself
            asyncio.run(_client(live.port, ["mqtt"], 1, 1))
        assert refused.value.response.status_code == 400
        assert live.adapter.connections == {LEGACY: 1, SDK: 1, "refused": 1}
    finally:
        live.close()
    assert (legacy["protocol"], sdk["protocol"]) == (LEGACY, SDK)
    assert legacy["info"] == sdk["info"] and legacy["channels"] == sdk["channels"]
    got = [[json.loads(p)["i"] for _, p in c["payloads"]] for c in (legacy, sdk)]
    for g in got:  # in order, none lost (the newest may come twice: re-sent to a client that just subscribed)
        assert g == sorted(g) and sorted(set(g)) == list(range(g[0], g[-1] + 1)), got
    with pytest.raises(OSError):  # closed: nothing listens any more
        socket.create_connection(("127.0.0.1", live.port), timeout=2.0).close()


def test_a_taken_port_is_an_os_error():
    with socket.create_server(("127.0.0.1", 0)) as taken, pytest.raises(OSError):
        LiveView("127.0.0.1", taken.getsockname()[1])
