"""The floor of one hop: a bare Zenoh put → router → another process's callback, no codec, no worker thread.

`measure_hop` starts `python -m bench.hop ENDPOINT NAMESPACE` (an echo: its subscriber's callback puts every
payload straight back) and pings it through the router at `endpoint`, one payload at a time, paced like the
perception frames (`rate_hz`: the processes idle between pings as the stages do between cycles). One hop is
half the round trip. `fcp bench latency` runs it beside the services, after its window: the five hops between
an ObjectList and its LocalPath (bridge → Data Processor → Decision Governor → Boundary Generator → Path
Optimizer → the bench) cost at least five of these, whatever the stages do.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

from bench.harness import percentiles
from common import topics
from common.transport import ZenohSettings, open_session

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD_BYTES = 2000  # about a partition or corridor message
WARMUP = 10  # pings left out of the figures (connections and routes settle)


def _keys(namespace: str) -> tuple[str, str]:
    """The ping and pong keys of `namespace`."""
    return topics.bench_hop(namespace, "ping"), topics.bench_hop(namespace, "pong")


def measure_hop(endpoint: str, namespace: str, rate_hz: float, count: int) -> dict[str, float]:
    """One-hop latency [ms] (round trip / 2) of `count` pings at `rate_hz` through the router at `endpoint`."""
    ping_key, pong_key = _keys(namespace)
    echo = subprocess.Popen([sys.executable, "-m", "bench.hop", endpoint, namespace], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    session = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    try:
        if echo.stdout is None or echo.stdout.readline().strip() != "ready":
            raise RuntimeError("the hop echo process did not start")
        back = threading.Event()
        sub = session.declare_subscriber(pong_key, lambda _: back.set())
        pub = session.declare_publisher(ping_key)
        payload = b"\0" * PAYLOAD_BYTES
        round_trips = []
        for i in range(count + WARMUP):
            back.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if back.wait(1.0) and i >= WARMUP:
                round_trips.append((time.perf_counter() - t0) * 1e3)
            time.sleep(1.0 / rate_hz)
        sub.undeclare()
        pub.undeclare()
        return percentiles([rt / 2 for rt in round_trips])
    finally:
        session.close()
        if echo.stdin is not None:
            echo.stdin.close()  # the echo ends at EOF
        try:
            echo.wait(timeout=10)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()


def echo_main(endpoint: str, namespace: str) -> int:
    """The echo side: put every ping straight back from the Zenoh callback; end at EOF on stdin."""
    ping_key, pong_key = _keys(namespace)
    session = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    pub = session.declare_publisher(pong_key)
    sub = session.declare_subscriber(ping_key, lambda sample: pub.put(sample.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
    pub.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(echo_main(sys.argv[1], sys.argv[2]))
