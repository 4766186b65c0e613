"""Decoding an MCAP file the way Foxglove's app does, independently of the code that wrote it.

Protobuf channels: the schema must be a FileDescriptorSet that python protobuf turns into the
named message type, and every message must parse with it. Json channels: the schema must pass
the rules of Foxglove's JSON-schema parser (object at the root, every array has `items` with a
`type`, `oneOf` only of numeric consts, `contentEncoding` only base64 on strings, no `anyOf`, no
object without `properties`) and every message must validate against it (jsonschema). Any other
encoding (msgpack, octet-stream) Foxglove does not decode.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import jsonschema
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

DECODED = ("protobuf", "json")
_SCALARS = ("boolean", "string", "number", "integer")


def json_schema_problems(schema: Any) -> list[str]:
    """Why Foxglove's JSON-schema parser would reject `schema` ([] when it accepts it)."""
    out: list[str] = []
    if not isinstance(schema, dict) or schema.get("type") != "object":
        return ["root: not {'type': 'object'}"]
    _object(schema, "root", out)
    return out


def _object(node: dict, path: str, out: list[str]) -> None:
    props = node.get("properties")
    if not isinstance(props, dict):
        out.append(f"{path}: object without properties")
        return
    for name, field in props.items():
        _field(field, f"{path}.{name}", out)


def _field(node: Any, path: str, out: list[str]) -> None:
    if not isinstance(node, dict):
        out.append(f"{path}: not a schema object")
        return
    for bad in ("anyOf", "allOf", "$ref"):
        if bad in node:
            out.append(f"{path}: {bad} is not supported")
            return
    if "oneOf" in node:
        alts = node["oneOf"]
        if not (isinstance(alts, list) and alts and all(
                isinstance(a, dict) and isinstance(a.get("const"), int | float) and not isinstance(a.get("const"), bool)
                for a in alts)):
            out.append(f"{path}: oneOf alternatives must all be numeric consts")
        return
    kind = node.get("type")
    if kind == "string":
        if node.get("contentEncoding", "base64") != "base64":
            out.append(f"{path}: contentEncoding {node['contentEncoding']!r}, only base64 is supported")
    elif kind in ("boolean", "number", "integer"):
        pass
    elif kind == "object":
        _object(node, path, out)
    elif kind == "array":
        items = node.get("items")
        if not isinstance(items, dict) or items.get("type") not in (*_SCALARS, "object"):
            out.append(f"{path}: array without items of a supported type")
        elif items["type"] == "object":
            _object(items, f"{path}[]", out)
        elif items["type"] == "string" and items.get("contentEncoding", "base64") != "base64":
            out.append(f"{path}[]: contentEncoding other than base64")
    else:
        out.append(f"{path}: unsupported type {kind!r}")


def protobuf_class(name: str, data: bytes):
    """The message class `name` from a FileDescriptorSet, built in a pool of its own."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode_log(path: str | Path) -> dict[str, Counter]:
    """{topic: Counter(decoded=..)} for every channel that decodes as Foxglove decodes; AssertionError
    naming the first channel or message that does not. Channels Foxglove cannot decode at all
    (msgpack, octet-stream) are counted under "undecodable"."""
    out: dict[str, Counter] = {}
    classes: dict[int, Any] = {}
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            n = out.setdefault(channel.topic, Counter())
            if channel.message_encoding not in DECODED:
                n["undecodable"] += 1
                continue
            assert schema is not None, f"{channel.topic}: no schema"
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf", f"{channel.topic}: schema encoding {schema.encoding}"
                cls = classes.get(schema.id)
                if cls is None:
                    cls = classes[schema.id] = protobuf_class(schema.name, schema.data)
                m = cls()
                m.ParseFromString(message.data)
            else:
                assert schema.encoding == "jsonschema", f"{channel.topic}: schema encoding {schema.encoding}"
                v = validators.get(schema.id)
                if v is None:
                    doc = json.loads(schema.data)
                    problems = json_schema_problems(doc)
                    assert not problems, f"{channel.topic} ({schema.name}): {problems[:5]}"
                    v = validators[schema.id] = jsonschema.Draft202012Validator(doc)
                v.validate(json.loads(message.data))
            n["decoded"] += 1
    return out
