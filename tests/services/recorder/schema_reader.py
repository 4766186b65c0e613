"""A reader of the raw log's `fcp/*` channels that knows only the file: msgpack, numpy, and each channel's JSON
Schema with its array annotations (element type, byte order, shape, order). Nothing of the code that wrote the
file is imported, so what it decodes, a stranger to this project decodes too."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

ARRAY = "fcpArray"  # the annotation, as the schema's $comment names it
ORDERS = {"little": "<", "big": ">"}


def read(value: Any, schema: dict) -> Any:
    """`value` (a msgpack-decoded field) as `schema` describes it: every binary field as a numpy array."""
    if "anyOf" in schema:
        if value is None:
            return None
        [alt] = [a for a in schema["anyOf"] if a.get("type") != "null"]
        return read(value, alt)
    if schema.get("format") == "binary":
        spec = schema[ARRAY]
        dtype = np.dtype(spec["elementType"]).newbyteorder(ORDERS[spec["byteOrder"]])
        shape = [-1 if n is None else n for n in spec["shape"]]
        return np.frombuffer(value, dtype).reshape(shape, order="C" if spec["order"] == "row-major" else "F")
    if schema.get("type") == "object" and "properties" in schema:
        props = schema["properties"]
        assert set(value) <= set(props), f"fields {sorted(set(value) - set(props))} not in the schema"
        return {k: read(v, props[k]) for k, v in value.items()}
    if schema.get("type") == "object":
        return {k: read(v, schema.get("additionalProperties", {})) for k, v in value.items()}
    if schema.get("type") == "array":
        return [read(v, schema.get("items", {})) for v in value]
    return value


def read_payload(data: bytes, schema: dict) -> dict:
    """A msgpack message payload read by its channel's schema."""
    assert "msgpack" in schema["$comment"]
    return read(msgpack.unpackb(data, raw=False), schema)


def plain(value: Any) -> Any:
    """Arrays as nested lists (a message's JSON-mode dump has them so)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [plain(v) for v in value]
    return value
