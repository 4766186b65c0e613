"""Live view: the recorder's viewer messages (scene, transforms, telemetry) served over the Foxglove WebSocket
protocol by the official SDK's server, to clients of either subprotocol (`foxglove.sdk.v1`: the Foxglove app;
`foxglove.websocket.v1`: Lichtblick, Foxglove Studio 1.x), and the run's controls (services/recorder/control.py)
as the protocol's services and parameters.

The SDK's server listens on a loopback port of its own; the public port is services/recorder/subprotocol.py's
adapter in front of it, which translates the older subprotocol's handshake and passes every byte after it.
The recorder advertises its namespace's viewer channels at start, so a client sees them before the first
cycle. A client that subscribes late gets the channel's newest message at once, so a topic written once (the
route) still shows.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Mapping, Sequence

import foxglove
from foxglove.websocket import (
    Capability,
    ChannelView,
    Client,
    MessageSchema,
    Parameter,
    ServerListener,
    Service,
    ServiceRequest,
    ServiceSchema,
    StatusLevel,
)

from common import topics
from common.transport import ServiceRuntime
from services.recorder.control import REQUEST_SCHEMA, RESPONSE_SCHEMA, SERVICES, RunControl, Value
from services.recorder.core import ChannelSpec, Entry
from services.recorder.scene import SCENE_ROOT
from services.recorder.subprotocol import SubprotocolAdapter

NAME = "fcp"
ENCODING = "json"  # of service requests and responses
LEVELS = {"info": StatusLevel.Info, "warning": StatusLevel.Warning, "error": StatusLevel.Error}


class LiveView:
    """A Foxglove WebSocket server on host:port (port 0: any free one; OSError when it is taken) fed with viewer
    entries; `attach` adds the run's controls."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765):
        self.context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._newest: dict[int, tuple[bytes, int]] = {}  # channel id → (data, log time [ns])
        self._lock = threading.Lock()
        self.control: RunControl | None = None
        self._decision_events = ""  # the key whose AdminEvents change the parameters
        self.server = foxglove.start_server(name=NAME, host="127.0.0.1", port=0, context=self.context,
                                            server_listener=_Listener(self), supported_encodings=[ENCODING],
                                            capabilities=[Capability.Services, Capability.Parameters])
        try:
            self.adapter = SubprotocolAdapter(host, port, self.server.port)
        except OSError:
            self.server.stop()
            raise
        self.port = self.adapter.port

    def attach(self, rt: ServiceRuntime, channels: Sequence[ChannelSpec] = ()) -> None:
        """Advertise `channels`, and serve the controls of `rt`'s run: the services swap_policy and hand_over,
        the parameters."""
        for spec in channels:
            self.advertise(spec)
        self.control = RunControl(rt, self.say, self.publish_parameters)
        self._decision_events = topics.events(rt.namespace, "decision")
        schema = ServiceSchema("fcp.Swap", request=_json_schema(REQUEST_SCHEMA), response=_json_schema(RESPONSE_SCHEMA))
        self.server.add_services([Service(name, schema=schema, handler=self._handler(name)) for name in SERVICES])

    def _handler(self, name: str) -> Callable[[ServiceRequest], bytes]:
        def handle(req: ServiceRequest) -> bytes:
            assert self.control is not None  # registered by attach
            return json.dumps(self.control.call(name, req.payload, req.client_id)).encode()

        return handle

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

    def feed(self, key: str, entries: Sequence[Entry]) -> None:
        """What the recorder made of a message on `key`: its viewer entries are served; a governor's AdminEvent
        refreshes the parameters."""
        for e in entries:
            if e.channel.topic.startswith(SCENE_ROOT + "/"):
                self.log(e)
        if key == self._decision_events and self.control is not None:
            self.control.changed()

    def resend(self, channel: ChannelView) -> None:
        """Log the newest message of `channel` again (for a client that just subscribed)."""
        with self._lock:
            newest = self._newest.get(channel.id)
        ch = next((c for c in self._channels.values() if c.id() == channel.id), None)
        if newest is not None and ch is not None:
            ch.log(newest[0], log_time=newest[1])

    def say(self, text: str, level: str) -> None:
        """A Status message to every client (shown among the viewer's alerts)."""
        self.server.publish_status(text, LEVELS[level])

    def publish_parameters(self, values: Mapping[str, Value]) -> None:
        """New parameter values to the clients that subscribed to them."""
        self.server.publish_parameter_values(_parameters(values))

    def close(self) -> None:
        if self.control is not None:
            self.control.close()
        self.adapter.close()
        self.server.stop()


def _json_schema(schema: Mapping[str, object]) -> MessageSchema:
    return MessageSchema(encoding=ENCODING, schema=foxglove.Schema(
        name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode()))


def _parameters(values: Mapping[str, Value]) -> list[Parameter]:
    # foxglove's stub wants the invariant list[AnyInnerParameterValue] for a list: a list[str] is one, but not to mypy
    return [Parameter(name, value=value) for name, value in values.items()]  # type: ignore[arg-type]


class _Listener(ServerListener):
    """The SDK's callbacks (on its threads); the Protocol's defaults ignore the rest."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.view.resend(channel)

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[Parameter]:
        control = self.view.control
        values = {} if control is None else control.parameters()
        return _parameters({k: v for k, v in values.items() if not param_names or k in param_names})

    def on_set_parameters(self, client: Client, parameters: list[Parameter],
                          request_id: str | None = None) -> list[Parameter]:
        control = self.view.control
        if control is None:
            return []
        return _parameters(control.set_parameters({p.name: p.get_value() for p in parameters}, client.id))
