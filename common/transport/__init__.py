"""Zenoh sessions from shared flags, and the runtime every service node runs on.

`ServiceRuntime` owns one session for one service instance: typed publishers that stamp
headers, subscribers whose Zenoh callbacks only park the raw sample and wake a single worker
thread (which decodes, validates, counts and calls the node), a liveliness token, 1 Hz
Diagnostics and the admin queryables. Nothing blocks in a Zenoh callback, and every handler
of a node runs on that one worker thread, so a node needs no locks of its own.
"""

from __future__ import annotations

from common.transport.parts import (
    AdminHandler,
    AdminRequest,
    RawSample,
    SubscriptionStats,
    TypedPublisher,
)
from common.transport.service import (
    ServiceRuntime,
)
from common.transport.settings import (
    DEFAULT_ENDPOINT,
    RUN_ENV,
    TX_QUEUE_DATA,
    M,
    ResolvedSettings,
    TransportError,
    ZenohSettings,
    add_zenoh_args,
    foreign_query,
    list_alive,
    open_router,
    open_session,
    query_admin,
    query_status,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "RUN_ENV",
    "TX_QUEUE_DATA",
    "AdminHandler",
    "AdminRequest",
    "M",
    "RawSample",
    "ResolvedSettings",
    "ServiceRuntime",
    "SubscriptionStats",
    "TransportError",
    "TypedPublisher",
    "ZenohSettings",
    "add_zenoh_args",
    "foreign_query",
    "list_alive",
    "open_router",
    "open_session",
    "query_admin",
    "query_status",
]
