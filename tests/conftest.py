"""Shared fixtures: a Zenoh router on a free loopback port (multicast scouting off)."""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Callable, Iterator

import pytest
from hypothesis import settings

from common.transport import TransportError, ZenohSettings, open_router

# Hypothesis' default deadline (200 ms an example) is a wall-clock limit: a loaded machine fails it.
# In CI the examples are derandomized (the same every run: a green CI stays green, a red one is
# reproducible); elsewhere, and with FCP_SLOW=1, every run draws new examples to find new defects.
settings.register_profile("fcp", deadline=None)
settings.register_profile("fcp-ci", deadline=None, derandomize=True, database=None)
settings.load_profile("fcp-ci" if os.environ.get("CI") and not os.environ.get("FCP_SLOW") else "fcp")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def zenoh_endpoint() -> Iterator[str]:
    """`tcp/127.0.0.1:<port>` of a router-mode session held for the whole test session."""
    last: Exception | None = None
    for _ in range(5):  # the port may be taken between probing and binding
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            router = open_router([endpoint])
        except TransportError as err:
            last = err
            continue
        try:
            yield endpoint
        finally:
            router.close()
        return
    raise RuntimeError(f"no router could be opened: {last}")


@pytest.fixture
def zenoh_settings(zenoh_endpoint: str) -> ZenohSettings:
    """Client-mode settings joining the test router, in a namespace of the test's own."""
    return ZenohSettings(mode="client", connect=(zenoh_endpoint,), namespace=f"t{uuid.uuid4().hex[:10]}")


def _wait_for(predicate: Callable[[], object], timeout: float = 30.0, what: str = "condition",
              every: float = 0.002) -> object:
    """Poll `predicate` every `every` [s] until truthy (returned) or fail after `timeout` [s]."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


@pytest.fixture
def wait_for() -> Callable[..., object]:
    """`wait_for(predicate, timeout=5.0, what=..., every=0.002)`: poll until truthy, fail on timeout."""
    return _wait_for
