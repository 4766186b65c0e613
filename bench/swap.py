"""`fcp bench swap`: live decision swaps during a distributed drive on a long road.

`fcp run` drives paper_comparative (perception at 20 Hz) and then an open road long enough for the swaps
(`long_road`: 70 m, about 12 s of driving, per hand-over and policy switch), every stage its own process.
Meanwhile this process alternates process hand-overs (a new governor started by the run's supervisor, the
old one stopped: `fcp swap … --replace`) and policy switches (`fcp swap …`), through remote/swap.py.
A run observer here keeps every ObjectList, scene, partition, corridor, local path, vehicle state and
admin event of the run (`SwapLog`); after the drive `check_handover` finds, for every scene from the first
planned cycle to the scenario's end, whether it got exactly one corridor, built from a partition of one
governor, and a local path following that corridor. Then no process of the run may be left
(launch/procs.py: by the run id in their environment).

tests/integration/test_swap.py runs the same drive with fewer swaps (`drive_with_swaps`).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bench.harness import SCENARIOS, percentiles
from common import strict_json, topics
from common.messages import (
    AdminEventMsg,
    CorridorMsg,
    FrenetObstaclesMsg,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    VehicleStateMsg,
)
from common.transport import Feed, RunObserver, TransportError, ZenohSettings, open_session
from common.usage import UsageError
from launch.procs import processes_of_run, wait_run_ended
from launch.supervisor import new_run_id
from nodekit.serving import PARENT_ENV
from remote.sim_clock import clock_state, wait_paused
from remote.swap import replace_governor, switch_policy

ROOT = Path(__file__).resolve().parents[1]
SWAP_ORDER = ("risk", "hysteresis", "cost")  # hand-over i starts SWAP_ORDER[i % 3], then switches to the next
KEPT = (ObjectListMsg, FrenetObstaclesMsg, PartitionMsg, CorridorMsg, LocalPathMsg, VehicleStateMsg, AdminEventMsg)
ROAD_PER_PAIR_M = 70.0  # [m] of road per hand-over + policy switch: ~12 s at paper_comparative's 6 m/s; a
# hand-over took 6.5 s (p50), 13.7 s at most, with a load average of 9 on 2 cores
SIM_FIRST_S, SIM_EVERY_S = 2.0, 1.0  # [s] simulated: the first swap as the car nears the parked cars, one a second
CRUISE_M_S = 6.0  # [m/s] paper_comparative's cruise speed: the road a sim-clock drive needs for its swaps


def register_bench(verbs: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = verbs.add_parser("swap", help="process hand-overs and policy switches during a distributed drive")
    p.add_argument("--swaps", type=int, default=100,
                   help="swaps in all, alternately a process hand-over and a policy switch (default 100: 50 + 50)")
    p.add_argument("--clock", choices=("sim", "wall"), default="sim",
                   help="sim (default): the drive in lockstep, each swap made with the clock paused between two "
                   "cycles, every --every simulated seconds: two runs give the same report; wall: real time, the "
                   "swaps one after the other as fast as they go, on --road-per-pair of road each pair")
    p.add_argument("--every", type=float, default=SIM_EVERY_S, metavar="S",
                   help=f"sim clock: simulated seconds between two swaps, the first at {SIM_FIRST_S:g} s "
                   f"(default {SIM_EVERY_S:g})")
    p.add_argument("--road-per-pair", type=float, default=ROAD_PER_PAIR_M, metavar="M",
                   help=f"wall clock: metres of open road per hand-over + switch pair (default {ROAD_PER_PAIR_M:g})")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="the run's folder: scenario, report, service and governor logs (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(run=run)


# -- the drive's scenario and log --------------------------------------------------------------
def long_road(out: Path, swaps: int, per_pair: float = ROAD_PER_PAIR_M) -> tuple[Path, float]:
    """paper_comparative with perception at 20 Hz, then an open road of `per_pair` [m] per swap pair:
    (the scenario file written to `out`, the road's length [m])."""
    d = json.loads((SCENARIOS / "paper_comparative.json").read_text())
    road = 150.0 + per_pair * ((swaps + 1) // 2)
    d["name"] = "paper_comparative_long_road"
    d["perception"]["rate_hz"] = 20.0
    d["reference_path"]["waypoints"].append([road + 40.0, 0.0])
    d["goal"]["s"] = road
    d["time_limit"] = road / 2.0
    out.write_text(json.dumps(d))
    return out, road


class SwapLog:
    """Every message of the kept types of run `run_id` in namespace `ns`, in arrival order per type (a feed of the
    run each: parked raw, decoded on read, so the Zenoh callback stays cheap and this process never slows the
    router's delivery)."""

    def __init__(self, session: zenoh.Session, ns: str, run_id: str):
        self._observer = RunObserver(session, run_id)
        keys = {ObjectListMsg: topics.objects(ns), FrenetObstaclesMsg: topics.frenet_obstacles(ns),
                PartitionMsg: topics.partition(ns), CorridorMsg: topics.corridor(ns),
                LocalPathMsg: topics.local_path(ns), VehicleStateMsg: topics.vehicle_state(ns),
                AdminEventMsg: f"{topics.diag_all(ns)}/events"}
        self._feeds: dict[type, Feed[Any]] = {model: self._observer.feed(keys[model], model) for model in KEPT}
        self._decoded: dict[type, list[Any]] = defaultdict(list)
        self._lock = threading.Lock()

    def get(self, model: type) -> list[Any]:
        with self._lock:
            self._decoded[model].extend(o.message for o in self._feeds[model].take())
            return list(self._decoded[model])

    def events(self, event: str, service: str | None = None) -> list[AdminEventMsg]:
        return [e for e in self.get(AdminEventMsg) if e.event == event and service in (None, e.service)]

    def close(self) -> None:
        self._observer.close()


# -- the check ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandoverCheck:
    """What the hand-overs did to the cycles of one drive, from its first planned cycle to its end."""

    scenes: list[int]  # cycles the Data Processor turned into a scene
    superseded_objects: int  # ObjectLists the Data Processor skipped for a newer one (upstream of the governors)
    without_corridor: list[int]  # scenes the Boundary Generator gave no corridor
    without_path: list[int]  # scenes whose corridor the Path Optimizer did not plan (superseded, or lost)
    violations: list[str]  # a scene with several corridors, a corridor of no partition, a path of another governor
    corridors: dict[int, CorridorMsg]  # the one corridor of each scene that has one
    governors: set[tuple[str, int, str]]  # (governor, epoch, policy) of every partition seen

    @property
    def epochs_in_order(self) -> bool:
        """The corridors follow the governors in turn: epochs never go back."""
        epochs = [self.corridors[c].epoch for c in sorted(self.corridors)]
        return epochs == sorted(epochs)

    @property
    def closed(self) -> list[int]:
        """Scenes whose corridor no governor's partition opened (governor '')."""
        return [c for c, corr in self.corridors.items() if not corr.governor]

    def to_json(self) -> dict[str, Any]:
        return {"cycles": len(self.scenes), "superseded_objects": self.superseded_objects,
                "cycles_without_corridor": len(self.without_corridor), "cycles_without_path": len(self.without_path),
                "closed_corridors": len(self.closed), "violations": self.violations[:20],
                "every_corridor_one_governor": not self.violations and not self.without_corridor and not self.closed,
                "epochs_in_order": self.epochs_in_order,
                "governors": len({g for g, _, _ in self.governors}),
                "policies": sorted({p for _, _, p in self.governors})}


def check_handover(log: SwapLog, end_cycle: int) -> HandoverCheck:
    """Every cycle the Data Processor turned into a scene, from the first planned one to `end_cycle`: its
    corridors (exactly one, from a partition of its governor and epoch) and local paths (following it).
    The Data Processor and the Path Optimizer keep only the newest input: on a loaded machine they skip a
    superseded one by design, upstream and downstream of the hand-over; those cycles are counted apart."""
    objects = sorted({m.header.cycle for m in log.get(ObjectListMsg)})
    scenes = sorted({m.header.cycle for m in log.get(FrenetObstaclesMsg)})
    paths: dict[int, list[LocalPathMsg]] = defaultdict(list)
    for m in log.get(LocalPathMsg):
        paths[m.header.cycle].append(m)
    corridors: dict[int, list[CorridorMsg]] = defaultdict(list)
    for m in log.get(CorridorMsg):
        corridors[m.header.cycle].append(m)
    partitions: dict[int, set[tuple[str, int]]] = defaultdict(set)
    for m in log.get(PartitionMsg):
        partitions[m.header.cycle].add((m.governor, m.epoch))
    first = min(paths, default=end_cycle + 1)
    wanted = [c for c in scenes if first <= c <= end_cycle]
    skipped = [c for c in objects if first <= c <= end_cycle and c not in set(scenes)]
    violations, one = [], {}
    for c in wanted:
        if len(corridors[c]) > 1:
            violations.append(f"cycle {c}: {len(corridors[c])} corridors")
        if not corridors[c]:
            continue
        corr = one[c] = corridors[c][0]
        source = c if corr.partition_cycle is None else corr.partition_cycle
        if corr.governor and (corr.governor, corr.epoch) not in partitions[source]:
            violations.append(f"cycle {c}: corridor of {corr.governor} epoch {corr.epoch}, of no partition "
                              f"(partitions {sorted(partitions[source])})")
        if c in paths and {(p.governor, p.epoch) for p in paths[c]} != {(corr.governor, corr.epoch)}:
            violations.append(f"cycle {c}: paths of {sorted({(p.governor, p.epoch) for p in paths[c]})}, "
                              f"corridor of {(corr.governor, corr.epoch)}")
    return HandoverCheck(
        scenes=wanted, superseded_objects=len(skipped), without_corridor=[c for c in wanted if not corridors[c]],
        without_path=[c for c in wanted if c in one and c not in paths], violations=violations, corridors=one,
        governors={(m.governor, m.epoch, m.policy) for m in log.get(PartitionMsg)})


# -- the drive ---------------------------------------------------------------------------------
@dataclass
class SwapDrive:
    """One `fcp run` with live swaps: what was done, and what it did."""

    run_id: str
    scenario: Path
    road_m: float
    swaps: list[dict[str, Any]] = field(default_factory=list)  # remote/swap.py's result of each swap, with "took_s"
    done_at_ns: list[int] = field(default_factory=list)  # wall clock when each swap returned
    error: str | None = None  # why the swaps stopped early
    run_rc: int | None = None  # `fcp run`'s exit code
    run_output: str = ""
    report: dict[str, Any] | None = None  # the run report
    end: AdminEventMsg | None = None  # the bridge's scenario_end event
    check: HandoverCheck | None = None
    left: list[int] = field(default_factory=list)  # pids of the run still running after it ended
    log: SwapLog | None = None

    @property
    def hand_overs(self) -> list[dict[str, Any]]:
        return [s for s in self.swaps if s["replace"]]

    @property
    def switches(self) -> list[dict[str, Any]]:
        return [s for s in self.swaps if not s["replace"]]

    @property
    def during_run(self) -> bool:
        """Every swap returned before the scenario's end."""
        return self.end is not None and all(t < self.end.header.stamp_ns for t in self.done_at_ns)


def _connect(settings: ZenohSettings, timeout: float) -> zenoh.Session:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return open_session(settings)
        except TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def _wait(pred: Callable[[], object], timeout: float, what: str, run: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if run.poll() is not None:
            raise UsageError(f"fcp run ended (exit {run.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise UsageError(f"no {what} within {timeout:.0f} s")
        time.sleep(0.05)


def drive_with_swaps(swaps: int, workdir: Path, progress: Callable[[str], None] = lambda _: None,
                     road_per_pair: float = ROAD_PER_PAIR_M, clock: str = "sim", every: float = SIM_EVERY_S
                     ) -> SwapDrive:
    """`fcp run` on a long road in `workdir`, `swaps` live swaps alternating hand-over and policy switch, then the
    checks. Sim clock: the swaps at SIM_FIRST_S + i·`every` [s] of simulated time, each with the clock paused
    between two cycles (`--pause-at`, then resumed to the next pause); wall clock: from the first local path on,
    one after the other, on `road_per_pair` [m] of road a pair. Nothing of the run is left running on return."""
    workdir.mkdir(parents=True, exist_ok=True)
    endpoint, ns, run_id = _free_endpoint(), f"bsw{uuid.uuid4().hex[:8]}", new_run_id()
    sim = clock == "sim"
    if sim:  # the road the drive covers until its last swap, twice over
        road_per_pair = 2.0 * every * CRUISE_M_S * 2.0
    scenario, road = long_road(workdir / "scenario.json", swaps, road_per_pair)
    drive = SwapDrive(run_id=run_id, scenario=scenario, road_m=road)
    report = workdir / "report.json"
    with open(workdir / "run.log", "w") as out:
        # PARENT_ENV: the run ends with this process however it ends (nodekit.serving.die_with_parent)
        run = subprocess.Popen(
            [sys.executable, "-m", "cli.main", "run", "--scenario", str(scenario), "--report", str(report),
             "--endpoint", endpoint, "--namespace", ns, "--run-id", run_id, "--log-dir", str(workdir / "logs"),
             "--clock", clock, *(["--pause-at", str(SIM_FIRST_S)] if sim else [])],
            stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
            env=dict(os.environ, **{PARENT_ENV: str(os.getpid())}))
    settings = ZenohSettings(mode="client", connect=(endpoint,), namespace=ns, run_id=run_id)
    session = log = None
    try:
        session = _connect(settings, 60.0)
        log = drive.log = SwapLog(session, ns, run_id)
        _wait(lambda: log.get(LocalPathMsg), 120.0, "first local path", run)
        for i in range(swaps):
            pair = i // 2
            paused = wait_paused(session, ns, run_id, timeout=120.0) if sim else None
            if sim and paused is None:
                drive.error = f"the drive ended before swap {i + 1}"
                break
            t0 = time.monotonic()
            try:
                if i % 2 == 0:
                    result = replace_governor(session, settings, SWAP_ORDER[pair % 3], timeout=60.0,
                                              log=workdir / f"gov{pair}.log")
                else:
                    result = switch_policy(session, ns, SWAP_ORDER[(pair + 1) % 3], run_id=run_id)
            except UsageError as err:
                drive.error = f"swap {i + 1}: {err}"
                break
            drive.swaps.append({**result, "took_s": round(time.monotonic() - t0, 3),
                                "from_cycle": None if paused is None else paused.frame})
            drive.done_at_ns.append(time.time_ns())
            if sim and i + 1 < swaps:  # on to the next swap's pause
                clock_state(session, ns, run_id, resume="", pause=str(SIM_FIRST_S + (i + 1) * every))
            elif sim:  # none after the last
                clock_state(session, ns, run_id, resume="")
            what = (f"hand-over to {result['new']['instance']} ({result['policy']}, epoch {result['new']['epoch']})"
                    if result["replace"] else f"policy {result['old']} → {result['new']}")
            progress(f"swap {i + 1}/{swaps}: {what} in {time.monotonic() - t0:.2f} s")
            if run.poll() is not None:
                drive.error = f"fcp run ended after {i + 1} swaps"
                break
        # the wall clock's drive takes its simulated time; the sim clock's as long as the stages take (the bridge's
        # guard ends a stalled one)
        drive.run_rc = run.wait(timeout=road / 2.0 + 180.0 if not sim else 3600.0)
        end = log.events("scenario_end", "vehicle_bridge")
        drive.end = end[0] if end else None
        if drive.end is not None:
            drive.check = check_handover(log, drive.end.header.cycle)
    finally:
        if run.poll() is None:  # a failed drive: stopped as Ctrl-C would
            os.killpg(run.pid, signal.SIGINT)
            try:
                run.wait(timeout=60)
            except subprocess.TimeoutExpired:
                run.kill()
                run.wait()
        drive.left = wait_run_ended(run_id, timeout=30.0)
        for pid in processes_of_run(run_id):  # reported above; a bench leaves nothing behind either way
            os.kill(pid, signal.SIGKILL)
        if log is not None:
            log.close()
        if session is not None:
            session.close()
    drive.run_output = (workdir / "run.log").read_text(errors="replace")
    if report.exists():
        drive.report = json.loads(report.read_text())
    return drive


def summary(drive: SwapDrive, asked: int) -> dict[str, Any]:
    """The bench's figures; `passed` when every swap was made during the drive, no scene missed a corridor
    or a path, every corridor followed one governor, the run passed and none of its processes is left."""
    check = drive.check.to_json() if drive.check else None
    if check is not None and drive.report is not None:  # the optimizer's own count of corridors it superseded
        dropped = drive.report["services"].get("optimizer", {}).get("dropped_by_key", {})
        check["corridors_superseded_at_optimizer"] = sum(n for k, n in dropped.items() if k.endswith("/corridor"))
    took = {kind: percentiles([s["took_s"] * 1e3 for s in group]) for kind, group in
            (("hand_over", drive.hand_overs), ("policy_switch", drive.switches))}
    passed = (len(drive.swaps) == asked and drive.error is None and drive.during_run and check is not None
              and check["cycles_without_corridor"] == 0 and check["cycles_without_path"] == 0
              and check["every_corridor_one_governor"] and check["epochs_in_order"]
              and drive.run_rc == 0 and bool(drive.report and drive.report.get("passed")) and not drive.left)
    return {
        "swaps": asked, "done": len(drive.swaps), "hand_overs": len(drive.hand_overs),
        "policy_switches": len(drive.switches), "error": drive.error, "during_run": drive.during_run,
        "run_id": drive.run_id, "road_m": drive.road_m, "scenario": str(drive.scenario),
        **(check or {"cycles": None}),
        "hand_over_ms": {k: round(v, 1) for k, v in took["hand_over"].items()},
        "policy_switch_ms": {k: round(v, 1) for k, v in took["policy_switch"].items()},
        "run_passed": bool(drive.report and drive.report.get("passed")), "run_exit": drive.run_rc,
        "processes_left": drive.left, "loadavg_1min": os.getloadavg()[0], "passed": passed,
    }


def run(args: argparse.Namespace) -> int:
    if args.swaps < 1 or not args.road_per_pair > 0:
        raise UsageError("--swaps must be at least 1 and --road-per-pair positive")
    workdir = args.log_dir or Path(tempfile.mkdtemp(prefix="fcp-bench-swap-"))

    def progress(text: str) -> None:
        if not args.json:
            print(text, file=sys.stderr, flush=True)

    if not args.every > 0:
        raise UsageError("--every must be positive")
    drive = drive_with_swaps(args.swaps, workdir, progress, args.road_per_pair, args.clock, args.every)
    out = summary(drive, args.swaps)
    if args.json:
        print(strict_json.dumps(out))
    else:
        print(f"{out['done']}/{out['swaps']} swaps ({out['hand_overs']} hand-overs, {out['policy_switches']} policy "
              f"switches) during a {out['road_m']:.0f} m drive: {out['cycles']} cycles, "
              f"{out.get('cycles_without_corridor')} without a corridor, {out.get('cycles_without_path')} without a "
              f"path ({out.get('corridors_superseded_at_optimizer')} corridors the optimizer superseded), every corridor of one governor: {out.get('every_corridor_one_governor')}; hand-over p50 "
              f"{out['hand_over_ms']['p50_ms']:.0f} ms; processes of the run left: {len(out['processes_left'])}; "
              f"{'PASSED' if out['passed'] else 'FAILED'}" + (f" ({out['error']})" if out["error"] else ""))
        print(f"run {drive.run_id}: files in {workdir}")
    return 0 if out["passed"] else 1
