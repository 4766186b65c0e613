"""`fcp bench latency`: perception frame published → local path received, across processes.

All pipeline services run as their own processes on a loopback Zenoh router (the supervisor of
`fcp up`, on a free port and a namespace of its own); the simulated vehicle bridge publishes
ObjectList frames at --rate (a temporary copy of the scenario with perception.rate_hz changed,
a long time limit and a cruise speed low enough that the goal is not reached in the run). A
session in this process subscribes to ObjectList and LocalPath and matches them by cycle id:
latency = LocalPath receive time − the ObjectList's publish stamp (header.stamp_ns, the same
machine clock). A cycle published in the window without a LocalPath is dropped.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.harness import SCENARIOS, percentiles
from common import topics
from common.codec import DecodeError, decode
from common.messages import LocalPathMsg, ObjectListMsg
from common.scenario import Scenario
from common.transport import TransportError
from runtime.supervisor import PIPELINE, ServiceSpec, Supervisor

GRACE_S = 1.0
"""How long after the window a cycle's path may still arrive [s]."""


def register_bench(verbs: argparse._SubParsersAction) -> None:
    p = verbs.add_parser("latency", help="distributed ObjectList → LocalPath latency and dropped cycles")
    p.add_argument("--rate", type=float, default=20.0, help="perception rate [Hz] (20 or 50)")
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="measured window [s]")
    p.add_argument("--warmup", type=float, default=3.0, metavar="S", help="run before the window [s]")
    p.add_argument("--scenario", default=str(SCENARIOS / "paper_comparative.json"), help="scenario JSON")
    p.add_argument("--log-dir", type=Path, default=None, help="service logs (default: a temporary folder)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(run=run)


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def bench_scenario(scenario: Scenario, rate_hz: float, run_s: float) -> Scenario:
    """The scenario with perception at rate_hz, a time limit past run_s and a cruise speed that
    keeps the ego short of the goal for run_s."""
    reach = 0.8 * (scenario.goal.s - scenario.ego.start.s) / run_s
    ego = scenario.ego.model_copy(update={"cruise_speed": max(min(scenario.ego.cruise_speed, reach), 0.3)})
    return scenario.model_copy(update={
        "perception": scenario.perception.model_copy(update={"rate_hz": rate_hz}),
        "time_limit": run_s + 120.0, "ego": ego,
    })


@dataclass
class _Tap:
    """Receive times [ns] and payloads of ObjectList and LocalPath; decoded after the run."""

    objects: list[tuple[int, bytes]] = field(default_factory=list)
    paths: list[tuple[int, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_objects(self, sample) -> None:
        t = time.time_ns()
        with self.lock:
            self.objects.append((t, sample.payload.to_bytes()))

    def on_path(self, sample) -> None:
        t = time.time_ns()
        with self.lock:
            self.paths.append((t, sample.payload.to_bytes()))


def _headers(items: list[tuple[int, bytes]], model: type) -> list[tuple[int, int, int]]:
    """(cycle, publish stamp [ns], receive time [ns]) of each decodable message."""
    out = []
    for t, raw in items:
        try:
            msg = decode(raw, model)
        except DecodeError:
            continue
        out.append((msg.header.cycle, msg.header.stamp_ns, t))
    return out


def latency_stats(objects: list[tuple[int, int, int]], paths: list[tuple[int, int, int]],
                  begin_ns: int, end_ns: int) -> dict:
    """Latency per cycle whose ObjectList was published in [begin, end): (cycle, stamp, receive) rows."""
    published = {c: (stamp, t) for c, stamp, t in objects if begin_ns <= stamp < end_ns}
    received: dict[int, int] = {}
    for c, _, t in paths:
        received.setdefault(c, t)
    lat = [(received[c] - stamp) / 1e6 for c, (stamp, _) in published.items() if c in received]
    from_receive = [(received[c] - t) / 1e6 for c, (_, t) in published.items() if c in received]
    return {
        "cycles": len(published),
        "dropped": sum(c not in received for c in published),
        **percentiles(lat),
        "receive_to_path_p50_ms": percentiles(from_receive)["p50_ms"],
    }


def measure(tap: _Tap, begin_ns: int, end_ns: int) -> dict:
    with tap.lock:
        objects, paths = list(tap.objects), list(tap.paths)
    return latency_stats(_headers(objects, ObjectListMsg), _headers(paths, LocalPathMsg), begin_ns, end_ns)


def run(args: argparse.Namespace) -> int:
    from common.usage import UsageError, scenario_arg

    if not args.rate > 0 or not args.duration > 0 or args.warmup < 0:
        raise UsageError("need --rate > 0, --duration > 0 and --warmup ≥ 0")
    scenario = scenario_arg(args.scenario)
    tmp = Path(tempfile.mkdtemp(prefix="fcp-latency-"))
    run_s = args.warmup + args.duration + 30.0
    path = tmp / "scenario.json"
    path.write_text(bench_scenario(scenario, args.rate, run_s).model_dump_json(exclude_none=True))
    namespace = f"bench-latency-{os.getpid()}"
    bridge = ["--bridge", "sim", "--scenario", str(path), "--start-timeout", "60"]
    specs = [ServiceSpec(name, bridge if name == "vehicle_bridge" else []) for name in PIPELINE]
    tap = _Tap()
    try:
        with Supervisor(specs, endpoint=_free_endpoint(), namespace=namespace,
                        log_dir=args.log_dir or tmp / "logs") as sup:
            subs = [sup.session.declare_subscriber(topics.objects(namespace), tap.on_objects),
                    sup.session.declare_subscriber(topics.local_path(namespace), tap.on_path)]
            if not sup.wait_alive(timeout=90.0):
                raise UsageError(f"services did not come up; see the logs in {sup.log_dir}")
            deadline = time.monotonic() + 90.0
            while not tap.paths:
                if time.monotonic() > deadline:
                    raise UsageError(f"no local path within 90 s; see the logs in {sup.log_dir}")
                time.sleep(0.05)
            time.sleep(args.warmup)
            begin = time.time_ns()
            time.sleep(args.duration)
            end = time.time_ns()
            time.sleep(GRACE_S)
            for sub in subs:
                sub.undeclare()
    except (TransportError, RuntimeError) as err:
        raise UsageError(str(err)) from None
    out = {"rate_hz": args.rate, "duration_s": args.duration, **measure(tap, begin, end),
           "scenario": scenario.name, "loadavg_1min": os.getloadavg()[0]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"latency at {args.rate:g} Hz over {args.duration:g} s ({out['cycles']} cycles, {out['dropped']} dropped): "
          f"p50 {out['p50_ms']:.2f}  p99 {out['p99_ms']:.2f}  max {out['max_ms']:.2f} ms "
          f"(load average {out['loadavg_1min']:.1f})")
    return 0

