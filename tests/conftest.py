"""Shared fixtures: a Zenoh router on a free loopback port (multicast scouting off)."""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Callable, Iterable, Iterator

import pytest
from hypothesis import Phase, settings

from common.transport import TransportError, ZenohSettings, open_router

# Hypothesis' default deadline (200 ms an example) is a wall-clock limit: a loaded machine fails it.
# In CI the examples are derandomized (the same every run: a green CI stays green, a red one is
# reproducible); elsewhere, and with FCP_SLOW=1, every run draws new examples to find new defects.
settings.register_profile("fcp", deadline=None)
settings.register_profile("fcp-ci", deadline=None, derandomize=True, database=None)
settings.load_profile("fcp-ci" if os.environ.get("CI") and not os.environ.get("FCP_SLOW") else "fcp")
# tests/test_mutants.py runs the tests against planted bugs with `--hypothesis-profile fcp-mutants`: a failing example
# is all it needs, not the smallest one (shrinking took 10 s of a 15 s run)
settings.register_profile("fcp-mutants", parent=settings.get_profile("fcp-ci"),
                          phases=[Phase.explicit, Phase.reuse, Phase.generate])


# xdist scheduling, for `pytest -n 2 --dist loadfile --no-loadscope-reorder` (what .ci/run runs). A work unit is
# a file, or one of these groups of files. "stack": the files that run the whole stack as containers or on the
# wall clock (a real-time drive, its verdict a car that stays safe in real time), one after the other on one
# worker, so no two of them ever run at once, and none beside more than the other worker's one file; the
# containers test third, when .ci/run's image build beside the installs has ended. The sim-clock drives
# (lockstep: the same report at any load) are units of their own. "recorded": the files that share the
# session's recorded run (tests/cli/conftest.py), built once. Units run longest first, the other files after
# them in collection order, so the short ones fill in at the end; the seconds are a file's tests summed in one
# `-n 2` run beside two other sessions' work (load 13-19, December 25 2026): their ratios count, not their size.
UNITS: dict[str, tuple[str, ...]] = {
    "stack": ("tests/integration/test_mushr_loop.py",  # 79 s
              "tests/integration/test_chaos.py",  # 62 s
              "tests/deploy/test_containers.py",  # 452 s (400 of them seven containers starting, twice)
              "tests/integration/test_swap.py",  # 115 s
              "tests/integration/test_live_view.py",  # 34 s (+ npm ci, 3-7 s, the first time)
              "tests/launch/test_supervisor.py"),  # 1 s
    "tests/composition/test_closed_loop.py": ("tests/composition/test_closed_loop.py",),  # 309 s
    "tests/integration/test_run.py": ("tests/integration/test_run.py",),  # 170 s
    "tests/bench/test_bench_smoke.py": ("tests/bench/test_bench_smoke.py",),  # 110 s
    "recorded": ("tests/cli/test_record.py", "tests/cli/test_replay.py"),  # 84 s
    "tests/services/vehicle_bridge/test_node.py": ("tests/services/vehicle_bridge/test_node.py",),  # 78 s
    "tests/integration/test_fuzz.py": ("tests/integration/test_fuzz.py",),  # 72 s
    "tests/test_mutants.py": ("tests/test_mutants.py",),  # 69 s (25 planted bugs, two at a time)
    "tests/cli/test_plan.py": ("tests/cli/test_plan.py",),  # 66 s
    "tests/integration/test_router_fault.py": ("tests/integration/test_router_fault.py",),  # 64 s
    "tests/integration/test_ownership.py": ("tests/integration/test_ownership.py",),  # 48 s
    "tests/integration/test_isolation.py": ("tests/integration/test_isolation.py",),  # 47 s
    "tests/bench/test_outage.py": ("tests/bench/test_outage.py",),  # 45 s
    "tests/cli/test_fuzz_input.py": ("tests/cli/test_fuzz_input.py",),  # 43 s
    "tests/deploy/test_security.py": ("tests/deploy/test_security.py",),  # 41 s
    "tests/deploy/test_multihost.py": ("tests/deploy/test_multihost.py",),  # 41 s
}
_UNIT_OF = {path: unit for unit, paths in UNITS.items() for path in paths}
_RANK = {unit: i for i, unit in enumerate(UNITS)}
_PLACE = {path: i for paths in UNITS.values() for i, path in enumerate(paths)}  # a file's turn in its group


def work_unit(nodeid: str) -> str:
    """The xdist work unit of a test: its file's group in UNITS, else its file."""
    path = nodeid.split("::", 1)[0]
    return _UNIT_OF.get(path, path)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """On xdist workers: the long units first, in UNITS' order, the files of a group in its order; every other
    file after them as collected. One process keeps pytest's order. (xdist tells a worker numprocesses None:
    `workerinput` is what marks one.)"""
    if not hasattr(config, "workerinput"):
        return
    order = {id(item): i for i, item in enumerate(items)}

    def turn(item: pytest.Item) -> tuple[int, int, int]:
        path = item.nodeid.split("::", 1)[0]
        return _RANK.get(work_unit(item.nodeid), len(_RANK)), _PLACE.get(path, 0), order[id(item)]

    items.sort(key=turn)


@pytest.hookimpl(optionalhook=True)  # xdist's hook: unknown to pytest without the plugin
def pytest_xdist_make_scheduler(config: pytest.Config, log: object) -> object:
    """loadfile, with the groups of UNITS as one unit each."""
    from xdist.scheduler import LoadFileScheduling

    class Units(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return work_unit(nodeid)

    return Units(config, log)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_endpoint() -> str:
    """`tcp/127.0.0.1:<port>` on a port free when asked: the endpoint of a run that opens its own router."""
    return f"tcp/127.0.0.1:{free_port()}"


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
    """`wait_for(predicate, timeout=30.0, what=..., every=0.002)`: poll until truthy, fail on timeout."""
    return _wait_for


def _check_recorded_all_published(services: dict[str, dict], names: Iterable[str], every: bool = True) -> None:
    """A run report's `services`: each named service's final `published` count is in the recording and the
    recorder itself dropped none. `every` (a sim-clock run: a step at a time in flight, nothing published while
    the run stops): all of it, the last message included; else (wall clock) but for the few messages Zenoh
    dropped on the way (seq gaps the recorder's file shows, at most 1 % of a service's and never its last)."""
    rec = services["recorder"]
    assert rec["dropped"] == 0, rec
    for name in names:
        published, missing = services[name]["published"], rec["missing_by_source"].get(name)
        assert missing is not None and missing <= (0 if every else max(2, published // 100)), (name, missing, published)
        assert rec["recorded_by_source"].get(name, 0) + missing == published, (name, missing, rec)


@pytest.fixture
def recorded_all_published() -> Callable[[dict[str, dict], Iterable[str]], None]:
    """`recorded_all_published(report["services"], names)`: see _check_recorded_all_published."""
    return _check_recorded_all_published
