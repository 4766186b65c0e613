"""Recorder core: which MCAP channel and schema each message goes to, and the Foxglove scene of a drive.

Pure: payloads in (key, bytes, receipt time), `Entry`s out; the node writes them with the `mcap`
package. Every key gets one channel, message encoding `msgpack`; a key whose message type is
known (`common.messages.message_for_key`) gets a `jsonschema` schema generated from the pydantic
model with `$defs` inlined. The schemas describe the msgpack data model, where a numeric array is
a `bin` value: in JSON terms a base64 string (`wire_jsonable` makes that mapping), annotated with
its element type, byte order and shape (`common.codec.ARRAY_KEYWORD`), so the file alone is enough
to decode it. A payload that
does not validate goes, unchanged, to a schemaless channel under `REJECTED_PREFIX`; a key with no
known message type to a schemaless channel of its own.

Alongside, `services.recorder.scene` turns the planner's messages into viewer channels under
`scene/<v>/`: Foxglove SDK `SceneUpdate`s and the `map` → `ego` `FrameTransform` (protobuf), and
one telemetry message per cycle (json, with a schema Foxglove's parser accepts).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

from pydantic import BaseModel

from common import topics
from common.codec import ARRAY_KEYWORD, WIRE_VERSION, DecodeError, decode
from common.messages import Stamped, message_for_key
from services.recorder.config import RecorderConfig
from services.recorder.scene import SCENE_SCHEMA, SceneBuilder, TelemetryBuilder, ViewMessage

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCENE_SCHEMA_NAME = SCENE_SCHEMA.name  # foxglove.SceneUpdate
PROFILE = "fcp"
WIRE_METADATA = "fcp.wire"  # channel metadata: the wire format version (common.codec.WIRE_VERSION) of its messages
REJECTED_PREFIX = "_rejected/"  # + the key: payloads that failed validation, as received
RAW_ENCODING = "application/octet-stream"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


# -- schemas -------------------------------------------------------------------------------
def inline_refs(schema: Mapping[str, Any]) -> dict[str, Any]:
    """`schema` with every local `$ref` to `#/$defs/X` replaced by X (recursively) and `$defs` dropped.

    Some viewers resolve no references, so each channel's schema is self-contained. A recursive
    model cannot be inlined: ValueError.
    """
    defs = schema.get("$defs", {})

    def resolve(node: Any, stack: tuple[str, ...]) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                name = ref.removeprefix("#/$defs/")
                if name in stack:
                    raise ValueError(f"recursive schema through {name}: cannot inline")
                if name not in defs:
                    raise ValueError(f"unresolved reference {ref}")
                target = resolve(defs[name], (*stack, name))
                rest = {k: resolve(v, stack) for k, v in node.items() if k != "$ref"}
                return {**target, **rest}
            return {k: resolve(v, stack) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(v, stack) for v in node]
        return node

    return resolve(dict(schema), ())


def _binary_as_base64(node: Any) -> Any:
    if isinstance(node, dict):
        out = {k: _binary_as_base64(v) for k, v in node.items()}
        if out.get("type") == "string" and out.get("format") == "binary":
            out["contentEncoding"] = "base64"  # a msgpack bin in the JSON data model
        return out
    if isinstance(node, list):
        return [_binary_as_base64(v) for v in node]
    return node


WIRE_NOTE = (f"Message encoding msgpack (a map of this schema's properties). A field of format binary is a msgpack "
             f"bin (in this schema's JSON terms a base64 string) that packs a numeric array as its {ARRAY_KEYWORD!r} "
             "annotation says: elementType (float64, uint32), byteOrder, shape (null: as many rows as the bytes "
             "hold) and order (row-major).")


def message_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The self-contained JSON Schema (2020-12) of a message as it travels (its serialised dump); `$comment`
    says how the msgpack payload maps onto it, each array field's annotation how to read its bytes."""
    schema = _binary_as_base64(inline_refs(model.model_json_schema(mode="serialization")))
    return {"$schema": JSON_SCHEMA_DIALECT, "$comment": WIRE_NOTE, **schema}


def wire_jsonable(obj: Any) -> Any:
    """A decoded msgpack value in the JSON data model the schemas describe: `bin` → base64 string."""
    if isinstance(obj, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(obj)).decode("ascii")
    if isinstance(obj, dict):
        return {str(k): wire_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [wire_jsonable(v) for v in obj]
    return obj


# -- channels and entries ------------------------------------------------------------------
@dataclass(frozen=True)
class SchemaSpec:
    name: str
    encoding: str  # "jsonschema" or "protobuf"
    data: bytes  # the JSON Schema (UTF-8), or a protobuf FileDescriptorSet


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    message_encoding: str
    schema: SchemaSpec | None  # None: a schemaless channel
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Entry:
    """One MCAP message to write."""

    channel: ChannelSpec
    log_time: int  # [ns] receipt, time.time_ns()
    publish_time: int  # [ns] the header's stamp_ns (receipt when there is no header)
    sequence: int  # the header's per-key seq, modulo 2³²
    data: bytes


def _schema_spec(name: str, schema: Mapping[str, Any]) -> SchemaSpec:
    return SchemaSpec(name=name, encoding=SCHEMA_ENCODING, data=json.dumps(schema, separators=(",", ":")).encode())


class ChannelBook:
    """The channel of each key, and one schema per message type (both built once)."""

    def __init__(self) -> None:
        self._schemas: dict[str, SchemaSpec] = {}
        self._channels: dict[str, ChannelSpec] = {}

    def schema(self, model: type[BaseModel]) -> SchemaSpec:
        name = f"fcp.{model.__name__}"
        spec = self._schemas.get(name)
        if spec is None:
            spec = self._schemas[name] = _schema_spec(name, message_schema(model))
        return spec

    def message(self, key: str) -> ChannelSpec:
        """Channel of `key`: msgpack with the message's schema, or schemaless for an unknown key."""
        spec = self._channels.get(key)
        if spec is None:
            model = message_for_key(key)
            if model is None:
                spec = ChannelSpec(key, MESSAGE_ENCODING, None, {"fcp.unknown": "true"})
            else:
                spec = ChannelSpec(key, MESSAGE_ENCODING, self.schema(model),
                                   {"fcp.message": model.__name__, WIRE_METADATA: str(WIRE_VERSION)})
            self._channels[key] = spec
        return spec

    def rejected(self, key: str) -> ChannelSpec:
        """Schemaless channel of the payloads on `key` that failed validation."""
        topic = REJECTED_PREFIX + key
        spec = self._channels.get(topic)
        if spec is None:
            spec = self._channels[topic] = ChannelSpec(topic, RAW_ENCODING, None, {"fcp.rejected_from": key})
        return spec

    def view(self, m: ViewMessage) -> ChannelSpec:
        """Channel of a viewer topic (scene, transforms, telemetry), with the schema the message carries."""
        spec = self._channels.get(m.topic)
        if spec is None:
            sch = self._schemas.get(m.schema_name)
            if sch is None:
                sch = self._schemas[m.schema_name] = SchemaSpec(m.schema_name, m.schema_encoding, m.schema_data)
            spec = self._channels[m.topic] = ChannelSpec(m.topic, m.message_encoding, sch)
        return spec


@dataclass
class Tally:
    """What the recorder has seen, per key."""

    recorded: dict[str, int] = field(default_factory=dict)  # valid messages, per key
    rejected: dict[str, int] = field(default_factory=dict)  # payloads that failed validation, per key
    scene: int = 0  # viewer messages written (scene updates, transforms, telemetry)

    def count(self, table: dict[str, int], key: str) -> None:
        table[key] = table.get(key, 0) + 1

    def answer(self, out: str | None, finished: bool) -> dict[str, object]:
        """The admin `recorded` reply: the file (None: live only), the counts per key, finished or not."""
        return {"file": out, "recorded": dict(self.recorded), "rejected": dict(self.rejected), "scene": self.scene,
                "finished": finished}

    def summary(self, out: str | None) -> str:
        """One line: how much was recorded where (None: live only)."""
        where = f"to {out}" if out is not None else "live only, no file"
        return (f"recorded {sum(self.recorded.values())} messages on {len(self.recorded)} keys "
                f"({sum(self.rejected.values())} rejected, {self.scene} viewer messages) {where}")


class RecorderCore:
    """Turns each received payload into the MCAP entries to write (the message, then any scene updates)."""

    def __init__(self, config: RecorderConfig | None = None):
        self.config = config or RecorderConfig()
        self.channels = ChannelBook()
        self.tally = Tally()
        self.views: dict[str, tuple[SceneBuilder, TelemetryBuilder]] = {}  # per vehicle namespace

    def ingest(self, key: str, payload: bytes, log_time: int) -> list[Entry]:
        model = message_for_key(key)
        if model is None:
            self.tally.count(self.tally.recorded, key)
            return [Entry(self.channels.message(key), log_time, log_time, 0, payload)]
        try:
            msg = decode(payload, model)
        except DecodeError:
            self.tally.count(self.tally.rejected, key)
            return [Entry(self.channels.rejected(key), log_time, log_time, 0, payload)]
        self.tally.count(self.tally.recorded, key)
        header = cast(Stamped, msg).header
        out = [Entry(self.channels.message(key), log_time, header.stamp_ns, header.seq & 0xFFFF_FFFF, payload)]
        if self.config.scene or self.config.telemetry:
            for m in self.view(key, msg, log_time):
                self.tally.scene += 1
                out.append(Entry(self.channels.view(m), log_time, header.stamp_ns, 0, m.data))
        return out

    def view(self, key: str, msg: BaseModel, log_time: int) -> list[ViewMessage]:
        """The viewer messages (scene, transforms, telemetry) a decoded message on `key` makes."""
        ch = topics.parse_channel(key)
        if ch is None:
            return []
        pair = self.views.get(ch.namespace)
        if pair is None:
            pair = self.views[ch.namespace] = (SceneBuilder(ch.namespace, self.config), TelemetryBuilder(ch.namespace))
        scene, telemetry = pair
        out = scene.update(msg, log_time) if self.config.scene else []
        if self.config.telemetry:
            out += telemetry.update(msg)
        return out
