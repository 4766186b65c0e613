"""Live view: the recorder's viewer messages (scene, transforms, telemetry) served over the Foxglove
WebSocket protocol by the official SDK's server (subprotocol `foxglove.sdk.v1`, which the Foxglove
app and Lichtblick accept).

The recorder advertises its namespace's viewer channels at start, so a client sees them before
the first cycle. A client that subscribes late gets the channel's newest message at once, so a
topic written once (the route) still shows.
"""

from __future__ import annotations

import threading

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from services.recorder.core import ChannelSpec, Entry

NAME = "fcp"


class LiveView:
    """A Foxglove WebSocket server on host:port (port 0: any free one) fed with viewer entries."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765):
        self.context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._newest: dict[int, tuple[bytes, int]] = {}  # channel id → (data, log time [ns])
        self._lock = threading.Lock()
        self.server = foxglove.start_server(name=NAME, host=host, port=port, context=self.context,
                                            server_listener=_Listener(self))
        self.port = self.server.port

    def advertise(self, spec: ChannelSpec) -> foxglove.Channel:
        """The live channel of `spec` (created, and so advertised to clients, on first use)."""
        ch = self._channels.get(spec.topic)
        if ch is None:
            s = spec.schema
            schema = None if s is None else foxglove.Schema(name=s.name, encoding=s.encoding, data=s.data)
            ch = self._channels[spec.topic] = foxglove.Channel(
                spec.topic, schema=schema, message_encoding=spec.message_encoding, context=self.context)
        return ch

    def log(self, e: Entry) -> None:
        ch = self.advertise(e.channel)
        with self._lock:
            self._newest[ch.id()] = (e.data, e.log_time)
        ch.log(e.data, log_time=e.log_time)

    def resend(self, channel: ChannelView) -> None:
        """Log the newest message of `channel` again (for a client that just subscribed)."""
        with self._lock:
            newest = self._newest.get(channel.id)
        ch = next((c for c in self._channels.values() if c.id() == channel.id), None)
        if newest is not None and ch is not None:
            ch.log(newest[0], log_time=newest[1])

    def close(self) -> None:
        self.server.stop()


class _Listener(ServerListener):
    """The SDK's callbacks (on its threads); the Protocol's defaults ignore the rest."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.view.resend(channel)
