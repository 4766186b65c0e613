"""`fcp bench latency`: perception frame published → local path received, across processes.

All pipeline services run as their own processes on a loopback Zenoh router (the supervisor of
`fcp up`, on a free port and a namespace of its own); the simulated vehicle bridge, on the wall clock
(`--clock wall`: latency is a real-time figure), publishes ObjectList frames at --rate (a temporary copy of the scenario with perception.rate_hz changed,
a long time limit and a cruise speed low enough that the goal is not reached in the run). A
run observer in this process (`RunObserver`: the run's messages only) takes ObjectList and LocalPath and
matches them by cycle id:
latency = LocalPath receive time − the ObjectList's publish stamp (header.stamp_ns, the same
machine clock). A cycle published in the window without a LocalPath is dropped.

Where the time goes (`stages_p50_ms`): the tap also takes the Frenet obstacles, partitions and
corridors, so each stage's share is the difference of the publish stamps on either side of it
(what arrives → decode → wait for the worker → core → build the message → publish: one hop in and
the stage's work), and `delivery` is the last hop (LocalPath published → received here);
`compute_p50_ms` is each service's own core time from its last Diagnostics, `breakdown_p50_ms` each stage's
share taken apart from the runtime's own windows in its Diagnostics (hop in, wait for the worker, decode,
core, glue, send: `breakdown`), and
`inputs_lost_by_service` the inputs a service dropped (superseded or evicted before its worker took
them) or rejected over the whole run, by key — where a `dropped` cycle was lost.

`hop_p50_ms`: right after the window, with the services still running, the floor of one hop on the same router
(bench/hop.py: a bare Zenoh put to another process's callback and back, halved, HOP_PINGS at the same rate);
`hop_floor_ms` is HOPS of them, what the hops between a frame and its path cost whatever the stages do.

`inprocess_p50_ms`: after the services stop, the same ObjectList frames (from WARMUP_REPLAY_S before the
window to its end, at the times they were published, so at the same rate) go through one
`composition.pipeline.Planner` in this process, and each `Planner.step` is timed: the cycle without hops.
The whole benchmark runs with BLAS/OpenMP on one thread, as the services do.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.chain import StageMsg, measure_chain
from bench.harness import SCENARIOS, percentiles, rerun_single_threaded, single_threaded
from bench.hop import measure_hop
from common import strict_json, topics
from common.messages import (
    CorridorMsg,
    DiagnosticsMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
)
from common.scenario import Scenario
from common.transport import Feed, Observed, RunObserver, TransportError
from composition.pipeline import Planner
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor

GRACE_S = 1.0
"""How long after the window a cycle's path may still arrive [s]."""
WARMUP_REPLAY_S = 3.0
"""Frames replayed in process before the window, so smoothing, sides and warm start are settled [s]."""

HOP_PINGS = 100
"""Pings of the hop floor measurement at most (at the bench's rate: 5 s at 20 Hz); fewer for a shorter window."""
HOPS = 5
"""Hops from a frame to its path: bridge → DP → DG → BG → PO → this process."""

#: The stages between the frame and its path: (name, the message it publishes).
STAGES: tuple[tuple[str, type[StageMsg]], ...] = (("perception_proc", FrenetObstaclesMsg), ("decision", PartitionMsg), ("bounds", CorridorMsg),
          ("optimizer", LocalPathMsg))
#: Each service's core time in its Diagnostics latency.
COMPUTE = ("perception_proc", "decision", "bounds", "optimizer")  # the stages whose node times its core as "core"
#: Each stage's input on the critical path and its output, as the runtime's latency windows name them
#: (`ServiceRuntime.leaf`: the key without the namespace).
CHAIN = {"perception_proc": ("perception/objects", "frenet/obstacles"), "decision": ("frenet/obstacles", "decision/partition"),
         "bounds": ("decision/partition", "corridor"), "optimizer": ("corridor", "path/local")}


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    """What this process received of the run, in arrival order: ObjectList, the stages' outputs and LocalPath
    (with their receive times and payloads as sent), and the last Diagnostics on each key. Filled by `collect`
    from the run observer's feeds, which decode only then (their Zenoh callbacks just park the payload)."""

    objects: list[Observed[ObjectListMsg]] = field(default_factory=list)
    paths: list[Observed[LocalPathMsg]] = field(default_factory=list)
    stages: dict[str, list[Observed[Any]]] = field(default_factory=lambda: {n: [] for n, _ in STAGES[:-1]})
    diagnostics: dict[str, DiagnosticsMsg] = field(default_factory=dict)
    _feeds: list[tuple[list[Any], Feed[Any]]] = field(default_factory=list)
    _diag: Feed[DiagnosticsMsg] | None = None

    @classmethod
    def of_run(cls, observer: RunObserver, namespace: str) -> _Tap:
        tap = cls()
        stage_keys = {"perception_proc": topics.frenet_obstacles(namespace), "decision": topics.partition(namespace),
                      "bounds": topics.corridor(namespace)}
        tap._feeds = [(tap.objects, observer.feed(topics.objects(namespace), ObjectListMsg)),
                      (tap.paths, observer.feed(topics.local_path(namespace), LocalPathMsg)),
                      *((tap.stages[name], observer.feed(stage_keys[name], model)) for name, model in STAGES[:-1])]
        tap._diag = observer.feed(topics.diag_all(namespace), DiagnosticsMsg)
        return tap

    def collect(self) -> None:
        """Take what arrived since the last `collect`."""
        for into, feed in self._feeds:
            into.extend(feed.take())
        if self._diag is not None:
            self.diagnostics.update({seen.key: seen.message for seen in self._diag.take()})


def _headers(items: list[Observed[Any]]) -> list[tuple[int, int, int]]:
    """(cycle, publish stamp [ns], receive time [ns]) of each message."""
    return [(o.message.header.cycle, o.message.header.stamp_ns, o.arrival_ns) for o in items]


def recorded_cycle(tap: _Tap) -> tuple[bytes, dict[str, bytes]]:
    """The frame and every stage's output of one cycle the whole pipeline carried (the middle one of those):
    what `bench.chain`'s relays send on, as it was sent."""
    feeds: dict[str, list[Observed[Any]]] = {"objects": list(tap.objects), "optimizer": list(tap.paths),
                                             **{name: tap.stages[name] for name, _ in STAGES[:-1]}}
    by_cycle: dict[str, dict[int, bytes]] = {}
    for name, items in feeds.items():
        by_cycle[name] = {}
        for o in items:
            by_cycle[name].setdefault(o.message.header.cycle, o.payload)
    common = sorted(set.intersection(*(set(c) for c in by_cycle.values())))
    if not common:
        raise RuntimeError("no cycle went through every stage")
    cycle = common[len(common) // 2]
    return by_cycle["objects"][cycle], {name: by_cycle[name][cycle] for name, _ in STAGES}


def latency_stats(objects: list[tuple[int, int, int]], paths: list[tuple[int, int, int]],
                  begin_ns: int, end_ns: int) -> dict[str, Any]:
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


def stage_stats(objects: list[tuple[int, int, int]], outputs: dict[str, list[tuple[int, int, int]]],
                begin_ns: int, end_ns: int) -> dict[str, float]:
    """p50 [ms] of each stage's share (its output's publish stamp − its input's) and of the last hop
    (`delivery`: LocalPath stamp → receive), over the cycles of the window that have every message."""
    first: dict[str, dict[int, tuple[int, int]]] = {}
    for name, rows in outputs.items():
        mine = first[name] = {}
        for c, stamp, t in rows:
            mine.setdefault(c, (stamp, t))
    shares: dict[str, list[float]] = {name: [] for name, _ in STAGES}
    shares["delivery"] = []
    for c, stamp, _ in objects:
        if not begin_ns <= stamp < end_ns or not all(c in first[name] for name, _ in STAGES):
            continue
        before = stamp
        for name, _ in STAGES:
            out_stamp, recv = first[name][c]
            shares[name].append((out_stamp - before) / 1e6)
            before = out_stamp
        shares["delivery"].append((recv - before) / 1e6)
    return {name: percentiles(ms)["p50_ms"] for name, ms in shares.items()}


def breakdown(diag: DiagnosticsMsg) -> dict[str, float] | None:
    """A stage's critical path from its Diagnostics, p50 of each part over the runtime's windows (the last 500
    messages) [ms]: `hop` (the input's publish stamp → this process's Zenoh callback), `wait` (→ its worker
    takes it), `decode`, `core`, `glue` (the rest of the handler: inputs, message building) and `send` (the
    output's stamping, encoding and put). None for a service not on the chain, or one without the windows yet."""
    if diag.service not in CHAIN:
        return None
    src, out = CHAIN[diag.service]
    lat = diag.latency_ms
    names = {"hop": f"{src}.hop", "wait": f"{src}.wait", "decode": f"{src}.decode", "handle": f"{src}.handle",
             "core": "core", "send": f"{out}.send"}
    if any(f"{n}.p50" not in lat for n in names.values()):
        return None
    parts = {k: lat[f"{n}.p50"] for k, n in names.items()}
    handle = parts.pop("handle")
    return {"hop": parts["hop"], "wait": parts["wait"], "decode": parts["decode"], "core": parts["core"],
            "glue": max(handle - parts["core"] - parts["send"], 0.0), "send": parts["send"]}


def from_diagnostics(diagnostics: dict[str, DiagnosticsMsg]
                     ) -> tuple[dict[str, float], dict[str, dict[str, int]], dict[str, dict[str, float]]]:
    """From each service's last Diagnostics: its stage's core time p50 [ms], the inputs it dropped
    (superseded or evicted before its worker took them; whole run) or rejected, by key, where any, and its
    stage's `breakdown`."""
    compute: dict[str, float] = {}
    lost: dict[str, dict[str, int]] = {}
    parts: dict[str, dict[str, float]] = {}
    for diag in diagnostics.values():
        if diag.service in COMPUTE and "core.p50" in diag.latency_ms:
            compute[diag.service] = diag.latency_ms["core.p50"]
        if (stage := breakdown(diag)) is not None:
            parts[diag.service] = stage
        mine = {f"dropped {k}": n for k, n in diag.dropped_by_key.items() if n}
        mine |= {f"rejected {k}": n for k, n in diag.rejected_by_key.items() if n}
        if mine:
            lost[diag.service] = mine
    return compute, lost, {k: parts[k] for k in CHAIN if k in parts}


def measure(tap: _Tap, begin_ns: int, end_ns: int) -> dict[str, Any]:
    heads = _headers(tap.objects)
    outputs = {name: _headers(tap.stages[name]) for name, _ in STAGES[:-1]}
    outputs["optimizer"] = _headers(tap.paths)
    diagnostics = tap.diagnostics
    compute, lost, parts = from_diagnostics(diagnostics)
    return {**latency_stats(heads, outputs["optimizer"], begin_ns, end_ns),
            "stages_p50_ms": stage_stats(heads, outputs, begin_ns, end_ns),
            "compute_p50_ms": compute, "breakdown_p50_ms": parts, "inputs_lost_by_service": lost}


def inprocess_cycles(scenario: Scenario, frames: list[Observed[ObjectListMsg]], begin_ns: int,
                     end_ns: int) -> list[float]:
    """`Planner.step` times [ms] of the window's frames, replayed in this process at the times they were
    published (from WARMUP_REPLAY_S before the window; the frames before only settle the planner's state)."""
    msgs = [o.message for o in frames if begin_ns - WARMUP_REPLAY_S * 1e9 <= o.message.header.stamp_ns < end_ns]
    msgs.sort(key=lambda m: m.header.stamp_ns)
    if not msgs:
        return []
    planner = Planner.for_scenario(scenario)
    out = []
    t_start, s_start = time.monotonic(), msgs[0].header.stamp_ns
    for msg in msgs:
        delay = (msg.header.stamp_ns - s_start) / 1e9 - (time.monotonic() - t_start)
        if delay > 0:
            time.sleep(delay)  # pacing: the frame's rate, as the services saw it
        objects, ego = msg.to_objects(), msg.to_ego()
        t0 = time.perf_counter()
        planner.step(objects, ego)
        if msg.header.stamp_ns >= begin_ns:
            out.append((time.perf_counter() - t0) * 1e3)
    return out


def _argv(args: argparse.Namespace) -> list[str]:
    return ["bench", "latency", "--rate", str(args.rate), "--duration", str(args.duration), "--warmup",
            str(args.warmup), "--scenario", str(args.scenario)] + (
        ["--log-dir", str(args.log_dir)] if args.log_dir else []) + (["--json"] if args.json else [])


def run(args: argparse.Namespace) -> int:
    from common.usage import UsageError, scenario_arg

    if not single_threaded():
        return rerun_single_threaded(_argv(args))
    if not args.rate > 0 or not args.duration > 0 or args.warmup < 0:
        raise UsageError("need --rate > 0, --duration > 0 and --warmup ≥ 0")
    scenario = scenario_arg(args.scenario)
    tmp = Path(tempfile.mkdtemp(prefix="fcp-latency-"))
    run_s = args.warmup + args.duration + 30.0
    path = tmp / "scenario.json"
    bench = bench_scenario(scenario, args.rate, run_s)
    path.write_text(bench.model_dump_json(exclude_none=True))
    namespace = f"bench-latency-{os.getpid()}"
    bridge = ["--bridge", "sim", "--clock", "wall", "--scenario", str(path), "--start-timeout", "60"]
    specs = [ServiceSpec(name, bridge if name == "vehicle_bridge" else []) for name in PIPELINE]
    tap = _Tap()
    try:
        with Supervisor(specs, endpoint=_free_endpoint(), namespace=namespace,
                        log_dir=args.log_dir or tmp / "logs") as sup:
            observer = RunObserver(sup.session, sup.run_id)
            tap = _Tap.of_run(observer, namespace)
            if not sup.wait_alive(timeout=90.0):
                raise UsageError(f"services did not come up; see the logs in {sup.log_dir}")
            deadline = time.monotonic() + 90.0
            while not tap.paths:
                if time.monotonic() > deadline:
                    raise UsageError(f"no local path within 90 s; see the logs in {sup.log_dir}")
                time.sleep(0.05)
                tap.collect()
            time.sleep(args.warmup)
            begin = time.time_ns()
            time.sleep(args.duration)
            end = time.time_ns()
            time.sleep(GRACE_S)
            observer.close()
            tap.collect()  # what the feeds parked before they closed
            pings = min(HOP_PINGS, max(20, round(args.rate * args.duration)))
            hop = measure_hop(sup.endpoint, namespace, args.rate, pings)
            frame, outputs = recorded_cycle(tap)
            chain = measure_chain(sup.endpoint, f"{namespace}-chain", args.rate, pings, frame, outputs)
    except (TransportError, RuntimeError) as err:
        raise UsageError(str(err)) from None
    shutil.rmtree(tmp, ignore_errors=True)  # the bench's scenario, and its logs unless --log-dir: kept on a failure
    distributed = measure(tap, begin, end)
    load = os.getloadavg()[0]
    inprocess = percentiles(inprocess_cycles(bench, tap.objects, begin, end))
    out = {"rate_hz": args.rate, "duration_s": args.duration, **distributed,
           "inprocess_p50_ms": inprocess["p50_ms"], "inprocess_p99_ms": inprocess["p99_ms"],
           "hop_p50_ms": hop["p50_ms"], "hop_floor_ms": HOPS * hop["p50_ms"],
           "chain_p50_ms": chain["p50_ms"], "chain_p99_ms": chain["p99_ms"], "chain_lost": chain["lost"],
           "scenario": scenario.name, "loadavg_1min": load}
    if args.json:
        print(strict_json.dumps(out))
        return 0
    print(f"latency at {args.rate:g} Hz over {args.duration:g} s ({out['cycles']} cycles, {out['dropped']} dropped): "
          f"p50 {out['p50_ms']:.2f}  p99 {out['p99_ms']:.2f}  max {out['max_ms']:.2f} ms "
          f"(load average {out['loadavg_1min']:.1f})")
    print(f"  in one process: p50 {out['inprocess_p50_ms']:.2f}  p99 {out['inprocess_p99_ms']:.2f} ms")
    print(f"  one bare hop: p50 {out['hop_p50_ms']:.3f} ms, so {HOPS} hops at least {out['hop_floor_ms']:.2f} ms")
    print(f"  the stages as relays without their work (bench/chain.py): p50 {out['chain_p50_ms']:.2f}  "
          f"p99 {out['chain_p99_ms']:.2f} ms ({out['chain_lost']} lost)")
    print("  per stage p50 [ms]: " + "  ".join(f"{k} {v:.2f}" for k, v in out["stages_p50_ms"].items())
          + "  (core: " + "  ".join(f"{k} {v:.2f}" for k, v in out["compute_p50_ms"].items()) + ")")
    for stage, parts in out["breakdown_p50_ms"].items():
        print(f"    {stage:<16}" + "  ".join(f"{k} {v:.3f}" for k, v in parts.items()))
    return 0

