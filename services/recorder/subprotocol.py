"""Both Foxglove WebSocket subprotocols on one port: a byte pipe in front of the SDK's server.

foxglove-sdk 0.30's server accepts the subprotocol `foxglove.sdk.v1` only and answers a client that offers
`foxglove.websocket.v1` (Lichtblick, Foxglove Studio 1.x, `@foxglove/ws-protocol`'s `FoxgloveClient`) with HTTP
400. The two are the same protocol under two names (Foxglove's statement, quoted in Lichtblick's PR #819 that
added the new name beside the old one), so nothing but the opening handshake needs translating: this adapter
listens on the public port, passes each connection to the SDK's server on a loopback port of its own, and for a
client that offers `foxglove.websocket.v1` but not `foxglove.sdk.v1` rewrites the request's
`Sec-WebSocket-Protocol` to `foxglove.sdk.v1` and the server's 101 answer back to `foxglove.websocket.v1`.
`Sec-WebSocket-Accept` depends on the key only, so the handshake stays valid. Every byte after it is passed
unchanged in both directions, so each client gets all the SDK serves (channels, services, parameters,
status) and the SDK's flow control: a slow viewer backs up through this pipe into the SDK's per-client queue.

`rewrite_request` and `rewrite_response` are pure (bytes in, bytes out); `SubprotocolAdapter` runs the pipes
on an asyncio loop in a thread of its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from dataclasses import dataclass

SDK = "foxglove.sdk.v1"  # what foxglove-sdk 0.30's server accepts
LEGACY = "foxglove.websocket.v1"  # what Lichtblick and @foxglove/ws-protocol offer
_HEADER = b"sec-websocket-protocol"
_END = b"\r\n\r\n"
MAX_HEAD = 16 * 1024  # [bytes] the longest handshake head passed on; a longer one is closed unanswered
_CHUNK = 64 * 1024  # [bytes] one read of a pipe


@dataclass(frozen=True)
class Handshake:
    """A client's handshake head as passed to the SDK, and whether it was translated from `LEGACY`."""

    head: bytes
    legacy: bool


def _protocols(line: bytes) -> list[str] | None:
    """The subprotocols a `Sec-WebSocket-Protocol` header line names; None for any other line."""
    name, sep, value = line.partition(b":")
    if not sep or name.strip().lower() != _HEADER:
        return None
    return [t.strip() for t in value.decode("latin-1").split(",") if t.strip()]


def offered(head: bytes) -> list[str]:
    """The subprotocols a handshake head offers, in order (every `Sec-WebSocket-Protocol` header)."""
    return [p for line in head.split(b"\r\n")[1:] for p in _protocols(line) or []]


def rewrite_request(head: bytes) -> Handshake:
    """The head to send the SDK: unchanged unless it offers `LEGACY` and not `SDK`, in which case its
    subprotocol headers become one `Sec-WebSocket-Protocol: foxglove.sdk.v1`. A head offering neither goes
    unchanged (the SDK refuses it, as before)."""
    protocols = offered(head)
    if SDK in protocols or LEGACY not in protocols:
        return Handshake(head, legacy=False)
    lines = head.split(b"\r\n")
    kept = [ln for ln in lines[1:] if _protocols(ln) is None]
    return Handshake(b"\r\n".join([lines[0], f"Sec-WebSocket-Protocol: {SDK}".encode(), *kept]), legacy=True)


def rewrite_response(head: bytes) -> bytes:
    """The SDK's answer to a translated handshake as the legacy client expects it: a 101 whose
    `Sec-WebSocket-Protocol: foxglove.sdk.v1` names `LEGACY` instead (any other answer unchanged)."""
    lines = head.split(b"\r\n")
    if b" 101 " not in lines[0] + b" ":
        return head
    legacy = f"Sec-WebSocket-Protocol: {LEGACY}".encode()
    return b"\r\n".join([lines[0], *(legacy if _protocols(ln) == [SDK] else ln for ln in lines[1:])])


class SubprotocolAdapter:
    """Listens on host:port (port 0: any free one; OSError when taken) and pipes every connection to the
    WebSocket server on 127.0.0.1:`upstream_port`, translating `LEGACY` handshakes (see the module)."""

    def __init__(self, host: str, port: int, upstream_port: int):
        self.upstream_port = upstream_port
        self._sock = socket.create_server((host, port), family=_family(host), backlog=64)
        self.port: int = self._sock.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.AbstractServer | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self.connections: dict[str, int] = {}  # handshakes answered, by the subprotocol the client got ("refused")
        started = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(started,), name="foxglove-subprotocol", daemon=True)
        self._thread.start()
        started.wait()

    def _run(self, started: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)

        async def begin() -> None:
            self._server = await asyncio.start_server(self._serve, sock=self._sock, limit=MAX_HEAD)

        self._loop.run_until_complete(begin())
        started.set()
        self._loop.run_forever()

    async def _serve(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
        self._writers.add(client_w)
        server_w: asyncio.StreamWriter | None = None
        try:
            try:
                request = rewrite_request(await client_r.readuntil(_END))
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError):
                return  # no handshake, or one longer than any browser sends
            server_r, server_w = await asyncio.open_connection("127.0.0.1", self.upstream_port, limit=MAX_HEAD)
            self._writers.add(server_w)
            for w in (client_w, server_w):
                _no_delay(w)
            server_w.write(request.head)
            answer = await server_r.readuntil(_END)
            if request.legacy:
                answer = rewrite_response(answer)
            client_w.write(answer)
            chosen = (offered(answer) or ["refused"])[0]
            self.connections[chosen] = self.connections.get(chosen, 0) + 1
            pipes = [asyncio.ensure_future(_pipe(client_r, server_w)), asyncio.ensure_future(_pipe(server_r, client_w))]
            # either side closing ends the connection: a WebSocket needs no half-open TCP
            _, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
            for p in pending:
                p.cancel()
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            return  # the SDK's server went away, or the client did
        finally:
            for writer in (client_w, server_w):
                if writer is not None:
                    self._writers.discard(writer)
                    writer.close()

    def close(self) -> None:
        """Stop listening, close every connection, end the thread."""
        if not self._thread.is_alive():
            return

        async def end() -> None:
            if self._server is not None:
                self._server.close()
            for w in list(self._writers):
                w.close()
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._loop.stop()

        asyncio.run_coroutine_threadsafe(end(), self._loop)
        self._thread.join(timeout=5.0)
        with contextlib.suppress(RuntimeError):  # a loop that did not stop in time
            self._loop.close()


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    """Copy until `src` ends; `drain` passes a slow reader's back-pressure on to the writer's side."""
    with contextlib.suppress(OSError):
        while data := await src.read(_CHUNK):
            dst.write(data)
            await dst.drain()


def _no_delay(w: asyncio.StreamWriter) -> None:
    sock = w.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET
