"""Zenoh sessions from shared flags, the runtime every service node runs on, and the client side.

`ServiceRuntime` (service.py) owns one session for one service instance and is composed of parts: a `Worker`
(worker.py: one thread that runs every handler of a node, so a node needs no locks of its own), subscriptions
whose Zenoh callbacks only park the raw sample with its arrival time and wake the worker (subscription.py),
typed publishers that stamp headers (publisher.py), the `Counters` behind its 1 Hz Diagnostics (counters.py)
and the admin answers (admin.py). Nothing blocks in a Zenoh callback.

From outside the services: the queries of a running system (client.py: liveliness, admin, status) and the
typed, run-filtered `RunObserver` (observer.py). How a run id travels and what is another run's: runs.py.
"""

from __future__ import annotations

from common.transport.admin import (
    AdminHandler,
    AdminRequest,
)
from common.transport.client import (
    list_alive,
    query_admin,
    query_json,
    query_latest,
    query_status,
)
from common.transport.observer import (
    AliveChange,
    DiagnosticsWatch,
    Feed,
    FeedCounts,
    Observed,
    RunObserver,
)
from common.transport.publisher import (
    TypedPublisher,
)
from common.transport.runs import (
    RUN_ENV,
    RUN_PARAMETER,
    foreign_message,
    foreign_payload,
    foreign_query,
)
from common.transport.service import (
    ServiceRuntime,
)
from common.transport.settings import (
    DEFAULT_ENDPOINT,
    TX_QUEUE_DATA,
    M,
    ResolvedSettings,
    TransportError,
    ZenohSettings,
    add_zenoh_args,
    open_router,
    open_session,
)
from common.transport.subscription import (
    RawSample,
    SubscriptionStats,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "RUN_ENV",
    "RUN_PARAMETER",
    "TX_QUEUE_DATA",
    "AdminHandler",
    "AdminRequest",
    "AliveChange",
    "DiagnosticsWatch",
    "Feed",
    "FeedCounts",
    "M",
    "Observed",
    "RawSample",
    "ResolvedSettings",
    "RunObserver",
    "ServiceRuntime",
    "SubscriptionStats",
    "TransportError",
    "TypedPublisher",
    "ZenohSettings",
    "add_zenoh_args",
    "foreign_message",
    "foreign_payload",
    "foreign_query",
    "list_alive",
    "open_router",
    "open_session",
    "query_admin",
    "query_json",
    "query_latest",
    "query_status",
]
