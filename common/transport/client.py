"""The client side of a running system's queries: who is alive (liveliness tokens), the admin queries of its
services, and their status (a Diagnostics snapshot each)."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from typing import Any

import zenoh

from common import topics
from common.codec import DecodeError, decode
from common.messages import DiagnosticsMsg
from common.transport.runs import RUN_PARAMETER, foreign_message
from common.transport.settings import M


def list_alive(
    session: zenoh.Session, namespace: str = topics.DEFAULT_NAMESPACE, timeout: float = 1.0
) -> list[topics.AliveKey]:
    """Every live service instance of `namespace` (liveliness tokens), sorted."""
    found = []
    for reply in session.liveliness().get(topics.alive_all(namespace), timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(topics.parse_alive(str(reply.ok.key_expr)))
            except ValueError:
                continue
    return sorted(set(found), key=lambda a: (a.service, a.instance))


def query_admin(
    session: zenoh.Session, key: str, *, parameters: Mapping[str, str] | None = None,
    payload: bytes | None = None, timeout: float = 1.0, run_id: str = "", expect: int | None = None,
) -> list[zenoh.Reply]:
    """Every reply to an admin query. Several instances of a service answer on the same key,
    so replies are not consolidated (Zenoh's default would keep only one).

    `run_id`: the querier's run (sent as the `run` parameter): a service of another run answers with an
    error and counts the query as rejected. `expect`: return once that many replies are in, instead of
    waiting out `timeout` [s] for a queryable whose process died but which the router still routes to."""
    params = dict(parameters or {})
    if run_id:
        params[RUN_PARAMETER] = run_id
    selector = key if not params else f"{key}?{';'.join(f'{k}={v}' for k, v in params.items())}"
    replies = []
    for reply in session.get(selector, timeout=timeout, payload=payload, consolidation=zenoh.ConsolidationMode.NONE):
        replies.append(reply)
        if expect is not None and len(replies) >= expect:
            break
    return replies


def query_status(
    session: zenoh.Session, namespace: str = topics.DEFAULT_NAMESPACE, service: str | None = None, timeout: float = 1.0,
    run_id: str = "",
) -> list[DiagnosticsMsg]:
    """The status (a Diagnostics snapshot) of every instance of `service` (None: of all services); with
    `run_id`, of that run's only."""
    key = topics.admin_any(namespace, "status") if service is None else topics.admin(namespace, service, "status")
    out = []
    for reply in query_admin(session, key, timeout=timeout, run_id=run_id):
        if reply.ok is not None:
            try:
                out.append(decode(reply.ok.payload.to_bytes(), DiagnosticsMsg))
            except DecodeError:
                continue
    return sorted(out, key=lambda d: (d.service, d.instance))


def query_json(session: zenoh.Session, key: str, *, run_id: str = "", timeout: float = 1.0) -> list[dict[str, Any]]:
    """The JSON-object replies of every instance answering an admin query on `key` (error replies and payloads that
    are not a JSON object are skipped); with `run_id`, of that run's instances only (`query_admin`)."""
    out = []
    for reply in query_admin(session, key, timeout=timeout, run_id=run_id):
        if reply.ok is None:
            continue
        try:
            value = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(value, dict):
            out.append(value)
    return out


def query_latest(session: zenoh.Session, key: str, model: type[M], *, run_id: str = "", timeout: float = 2.0,
                 log: logging.Logger | None = None) -> M | None:
    """The message a queryable on data key `key` answers with (the bridge's route, bounds' newest corridor), of run
    `run_id` (`foreign_message`: another run's answer on the same router is passed over); None when none answers in
    `timeout` [s] or the session closes. What is passed over is logged at debug level on `log`."""
    log = log or logging.getLogger("fcp.transport")
    try:
        for reply in session.get(key, timeout=timeout):
            if reply.ok is None:
                continue
            try:
                msg = decode(reply.ok.payload.to_bytes(), model)
            except DecodeError as err:
                log.debug("query %s: %s", key, err)
                continue
            if foreign_message(msg, run_id) is None:
                return msg
    except Exception as err:  # noqa: BLE001 — no answer yet, a closing session: the subscription still serves
        log.debug("query %s: %s", key, err)
    return None
