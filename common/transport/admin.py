"""The answering side of a service's admin queries: a request as its handler sees it, and the replies."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import zenoh
from pydantic import BaseModel

from common.codec import ENCODING, encode
from common.messages import DiagnosticsMsg
from common.transport.settings import quietly


@dataclass(frozen=True)
class AdminRequest:
    key: str
    parameters: dict[str, str]
    payload: bytes | None

    @classmethod
    def of(cls, query: zenoh.Query) -> AdminRequest:
        return cls(key=str(query.key_expr), parameters=dict(cast("Mapping[str, str]", query.parameters)),
                   payload=None if query.payload is None else query.payload.to_bytes())


AdminHandler = Callable[[AdminRequest], "BaseModel | Mapping[str, Any] | bytes"]


def reply_msgpack(query: zenoh.Query, key: str, msg: BaseModel) -> None:
    query.reply(key, encode(msg), encoding=zenoh.Encoding(ENCODING))


def reply_json(query: zenoh.Query, key: str, body: Mapping[str, Any]) -> None:
    query.reply(key, json.dumps(dict(body)).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)


def answer(query: zenoh.Query, key: str, handler: AdminHandler, req: AdminRequest, log: logging.Logger) -> None:
    """Run `handler` and reply with what it returns: a message msgpack-encoded, bytes as given, a mapping as
    JSON; an exception as a reply error. The query is dropped after (final for its caller)."""
    try:
        result = handler(req)
        if isinstance(result, BaseModel):
            reply_msgpack(query, key, result)
        elif isinstance(result, bytes):
            query.reply(key, result)
        else:
            reply_json(query, key, result)
    except Exception as err:  # noqa: BLE001 — any failure of an admin call is the caller's reply
        log.warning("admin %s failed: %s", key, err)
        reason = f"{type(err).__name__}: {err}".encode()
        quietly(lambda: query.reply_err(reason))
    finally:
        quietly(query.drop)


def answer_status(query: zenoh.Query, key: str, diag: DiagnosticsMsg) -> None:
    """A status query's reply: the Diagnostics snapshot, as JSON when asked (`format=json`), else msgpack."""
    if query.parameters.get("format") == "json":
        query.reply(key, diag.model_dump_json().encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
    else:
        reply_msgpack(query, key, diag)


def answer_config(query: zenoh.Query, key: str, service: str, instance: str, config: BaseModel | None) -> None:
    """A config query's reply (JSON): which instance, and the config it runs with."""
    reply_json(query, key, {"service": service, "instance": instance,
                            "config": None if config is None else config.model_dump(mode="json")})
