"""`fcp export L.mcap --foxglove OUT.mcap`: a copy of a log in which every channel decodes in Foxglove.

The recorded `fcp/*` channels are msgpack (replay needs them byte-exact), which Foxglove does not
decode. The copy re-encodes each as json with a schema inside what Foxglove's JSON-schema parser
accepts: numeric arrays (msgpack `bin`) become flat number arrays (row-major; the description
gives the row width), optional fields are left out when None instead of `anyOf` with null, a
dict becomes an array of {key, value} objects. Payloads with no message type (unknown keys,
rejected payloads) become {size, data} with the bytes as base64. Viewer channels (protobuf scene,
json telemetry) are copied unchanged, and so are the file's metadata records and the channels'
metadata.
"""

from __future__ import annotations

import base64
import functools
import json
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from common.codec import ARRAY_KEYWORD, DecodeError, decode
from common.messages import message_for_key
from services.recorder.core import JSON_SCHEMA_DIALECT, MESSAGE_ENCODING, PROFILE, inline_refs
from services.recorder.log import LogError, McapRecord

JSON = "json"
JSONSCHEMA = "jsonschema"
RAW_SCHEMA_NAME = "fcp.RawPayload"
RAW_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT, "title": RAW_SCHEMA_NAME, "type": "object",
    "description": "a payload with no message type (unknown key, or rejected by validation), as received",
    "properties": {"size": {"type": "integer", "description": "[bytes]"},
                   "data": {"type": "string", "contentEncoding": "base64"}},
}


class SchemaError(ValueError):
    """A message schema this export cannot express in Foxglove's JSON-schema subset."""


def _nullable(node: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The non-null alternative of an Optional's `anyOf` [X, null]; None for anything else."""
    alts = node.get("anyOf")
    if not isinstance(alts, list):
        return None
    rest = [a for a in alts if a.get("type") != "null"]
    if len(rest) != 1 or len(rest) == len(alts):
        raise SchemaError(f"anyOf other than an optional value: {alts}")
    return rest[0]


def _is_binary(node: Mapping[str, Any]) -> bool:
    return node.get("type") == "string" and node.get("format") == "binary"


def _notes(node: Mapping[str, Any]) -> dict[str, Any]:
    return {k: node[k] for k in ("title", "description") if k in node}


def foxglove_schema(node: Mapping[str, Any]) -> dict[str, Any]:
    """A pydantic serialisation schema (refs inlined) as a Foxglove-parsable JSON Schema."""
    inner = _nullable(node)
    if inner is not None:
        return {**foxglove_schema(inner), **_notes(node)}
    if _is_binary(node):
        shape = node.get(ARRAY_KEYWORD, {}).get("shape", [None])
        rows = f", {shape[1]} numbers a row" if len(shape) > 1 else ""
        return {"type": "array", "items": {"type": "number"},
                "description": f"{node.get('description', '')} (flattened row-major{rows})".lstrip()}
    kind = node.get("type")
    if kind == "object" and "properties" in node:
        props = node["properties"]
        required = [k for k in node.get("required", []) if _nullable(props[k]) is None]
        out = {**_notes(node), "type": "object", "properties": {k: foxglove_schema(v) for k, v in props.items()}}
        return out | ({"required": required} if required else {})
    if kind == "object":  # a dict: Foxglove's parser needs named fields
        value = foxglove_schema(node.get("additionalProperties") or {"type": "string"})
        return {**_notes(node), "type": "array", "description": node.get("description", "map, as key/value pairs"),
                "items": {"type": "object", "properties": {"key": {"type": "string"}, "value": value}}}
    if kind == "array":
        items = foxglove_schema(node.get("items", {}))
        if items.get("type") == "array":
            raise SchemaError("array of arrays")
        return {**_notes(node), "type": "array", "items": items}
    if kind in ("string", "number", "integer", "boolean"):
        return {k: v for k, v in node.items() if k != "format"}
    raise SchemaError(f"unsupported schema node {dict(node)}")


def foxglove_value(value: Any, node: Mapping[str, Any]) -> Any:
    """A message's JSON-mode dump in the shape `foxglove_schema(node)` describes."""
    inner = _nullable(node)
    if inner is not None:
        return foxglove_value(value, inner)
    if _is_binary(node):
        return np.asarray(value).ravel().tolist()
    kind = node.get("type")
    if kind == "object" and "properties" in node:
        props = node["properties"]
        return {k: foxglove_value(v, props[k]) for k, v in value.items() if v is not None and k in props}
    if kind == "object":
        sub = node.get("additionalProperties") or {"type": "string"}
        return [{"key": str(k), "value": foxglove_value(v, sub)} for k, v in value.items()]
    if kind == "array":
        return [foxglove_value(v, node.get("items", {})) for v in value]
    return value


@functools.cache
def _serialization_schema(model: type[BaseModel]) -> dict[str, Any]:
    # Built once per type: pydantic's schema generation costs ~ms, a log has 10⁴–10⁵ messages.
    return inline_refs(model.model_json_schema(mode="serialization"))


def model_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The Foxglove-parsable JSON Schema of a message type, as the export writes it."""
    return {"$schema": JSON_SCHEMA_DIALECT, **foxglove_schema(_serialization_schema(model))}


def model_value(msg: BaseModel) -> dict[str, Any]:
    """A decoded message as the export writes it (matches `model_schema`)."""
    return foxglove_value(msg.model_dump(mode="json"), _serialization_schema(type(msg)))


# -- the copy ------------------------------------------------------------------------------
@dataclass
class ExportedChannel:
    topic: str
    source_encoding: str
    encoding: str
    schema: str | None
    messages: int = 0


@dataclass
class ExportResult:
    channels: dict[str, ExportedChannel] = field(default_factory=dict)
    metadata: int = 0  # metadata records copied
    complete: bool = True  # False: the source had no summary, read up to its torn end

    def describe(self) -> str:
        lines = [f"{c.topic}: {c.messages} messages, {c.source_encoding} → {c.encoding} ({c.schema})"
                 for c in sorted(self.channels.values(), key=lambda c: c.topic)]
        head = (f"{sum(c.messages for c in self.channels.values())} messages on {len(self.channels)} channels, "
                f"{self.metadata} metadata records" + ("" if self.complete else " (source torn: read up to its end)"))
        return "\n".join([head, *lines])


def _records(f: BinaryIO) -> tuple[Iterator[McapRecord], list[Metadata], bool]:
    """(schema, channel, message) of every message, the metadata records, and whether the file is complete."""
    try:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError):
        summary = None
    if summary is not None and summary.chunk_indexes:
        return reader.iter_messages(log_time_order=True), list(reader.iter_metadata()), True
    f.seek(0)

    def linear() -> Iterator[McapRecord]:
        try:
            yield from NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)
        except (McapError, struct.error, ValueError, EOFError):
            return  # torn at the end: keep what was read
    return linear(), [], False


class _Copy:
    def __init__(self, writer: Writer):
        self.writer = writer
        self.schemas: dict[str, int] = {}
        self.channels: dict[int, tuple[int, str, type[BaseModel] | None]] = {}  # source id → (id, how, model)
        self.result = ExportResult()

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self.schemas.get(name)
        if sid is None:
            sid = self.schemas[name] = self.writer.register_schema(name, encoding, data)
        return sid

    def channel(self, schema: Schema | None, channel: Channel) -> tuple[int, str, type[BaseModel] | None]:
        known = self.channels.get(channel.id)
        if known is not None:
            return known
        meta = dict(channel.metadata)
        model = message_for_key(channel.topic) if channel.message_encoding == MESSAGE_ENCODING else None
        if channel.message_encoding in ("protobuf", JSON) and schema is not None:
            how, enc, name = "copy", channel.message_encoding, schema.name
            sid = self.schema(schema.name, schema.encoding, bytes(schema.data))
        elif model is not None:
            how, enc, name = "model", JSON, f"fcp.{model.__name__}"
            sid = self.schema(name, JSONSCHEMA, json.dumps(model_schema(model), separators=(",", ":")).encode())
        else:
            how, enc, name = "raw", JSON, RAW_SCHEMA_NAME
            sid = self.schema(name, JSONSCHEMA, json.dumps(RAW_SCHEMA, separators=(",", ":")).encode())
        meta["fcp.source_encoding"] = channel.message_encoding
        cid = self.writer.register_channel(channel.topic, enc, sid, meta)
        self.result.channels[channel.topic] = ExportedChannel(channel.topic, channel.message_encoding, enc, name)
        known = self.channels[channel.id] = (cid, how, model)
        return known

    def message(self, schema: Schema | None, channel: Channel, msg: Message) -> None:
        cid, how, model = self.channel(schema, channel)
        data = bytes(msg.data)
        if how == "model" and model is not None:  # "model": the key's message type, never None
            try:
                data = json.dumps(model_value(decode(data, model)), separators=(",", ":"), allow_nan=False).encode()
            except (DecodeError, ValueError):
                # Not a valid message after all: keep its bytes visible rather than drop it.
                data = json.dumps({"size": len(data), "data": base64.b64encode(data).decode()}).encode()
        elif how == "raw":
            data = json.dumps({"size": len(data), "data": base64.b64encode(data).decode()}).encode()
        self.writer.add_message(cid, log_time=msg.log_time, data=data, publish_time=msg.publish_time,
                                sequence=msg.sequence)
        self.result.channels[channel.topic].messages += 1


def export_foxglove(src: str | Path, dst: str | Path) -> ExportResult:
    """Write the Foxglove-viewable copy of the log at `src` to `dst`; LogError when `src` is not MCAP."""
    src, dst = Path(src), Path(dst)
    try:
        f = open(src, "rb")  # noqa: SIM115 — closed below
    except OSError as err:
        raise LogError(f"{src}: {err.strerror}") from None
    with f, open(dst, "wb") as out:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{src}: not an MCAP file")
        f.seek(0)
        writer = Writer(out, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile=PROFILE, library="fcp-export")
        copy = _Copy(writer)
        messages, metadata, complete = _records(f)
        for schema, channel, msg in messages:
            copy.message(schema, channel, msg)
        for m in metadata:
            writer.add_metadata(m.name, dict(m.metadata))
        copy.result.metadata, copy.result.complete = len(metadata), complete
        writer.finish()
    return copy.result
