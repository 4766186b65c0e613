"""The distributed runtime: `fcp service`, `fcp router`, `fcp up`, `fcp run`, `fcp demo`, `fcp status`."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from cli.commands import UsageError, add_prediction_flag, fmt_num, scenario_arg
from common import strict_json, topics
from common.codec import DecodeError, decode
from common.messages import DiagnosticsMsg
from common.metrics import CollisionEvent
from common.scenario import Scenario
from common.signals import StopRequest
from common.transport import (
    TransportError,
    ZenohSettings,
    add_zenoh_args,
    list_alive,
    open_router,
    open_session,
    query_status,
)
from runtime.node_common import die_with_parent
from runtime.supervisor import PIPELINE, RECORDER, SERVICES, STOP_GRACE, ServiceSpec, Supervisor
from runtime.swap import governor_states
from services.recorder.log import LogError, read_log
from services.recorder.summary import recorded_counts

REPO_SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
# `fcp run` scores a drive: lockstep, as `fcp sim` does. `fcp demo` and `fcp up` are watched: lockstep paced at
# real time, which looks like real time on a machine that keeps up and never misses a deadline on one that does
CLOCK_DEFAULTS = {"run": "sim", "demo": "sim", "up": "sim"}
DEFAULT_SCENARIO = REPO_SCENARIOS / "paper_comparative.json"
FOXGLOVE_PORT = 8765  # the Foxglove app's default for a WebSocket connection


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("service", help="run one service in this process", add_help=False)
    p.add_argument("name", choices=SERVICES)
    p.add_argument("args", nargs=argparse.REMAINDER, help="the service's own flags (--help for them)")
    p.set_defaults(run=run_service)

    p = sub.add_parser("router", help="a Zenoh router (router-mode session)")
    p.add_argument("--listen", action="append", metavar="EP",
                   help="endpoint, repeatable (default: the config file's, else tcp/127.0.0.1:7447)")
    # -c as zenohd spells it: the router stand-in image (deploy/offline-images.sh) takes zenohd's arguments
    p.add_argument("-c", "--zenoh-config", type=Path, metavar="FILE")
    p.set_defaults(run=run_router)

    for name, helptext in (("up", "start every service as its own process and supervise them"),
                           ("run", "closed loop over the distributed services, in real time; writes a report"),
                           ("demo", "the main job: paper_comparative over the distributed services")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--scenario", default=None if name == "run" else str(DEFAULT_SCENARIO),
                       required=name == "run", help="scenario JSON file, or a CommonRoad XML file")
        p.add_argument("--bridge", choices=("sim", "mushr") if name == "up" else ("sim",), default="sim",
                       help="vehicle backend")
        clock_default = CLOCK_DEFAULTS[name]
        p.add_argument("--clock", choices=("sim", "wall"), default=None,
                       help="sim: lockstep, the bridge owns simulated time and steps once every stage answered, so "
                       "the drive is `fcp sim`'s whatever the load; wall: real time, a stage that falls behind misses "
                       f"its deadline (default {clock_default}; the mushr backend is always wall)")
        p.add_argument("--time-scale", type=positive_float, default=None, metavar="X",
                       help="wall clock: simulated seconds per wall second (default 1); sim clock: at most that many "
                       f"(default {'1, watchable' if name != 'run' else 'none: as fast as the stages answer'})")
        p.add_argument("--seed", type=int, help="perception-noise seed")
        p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
        add_prediction_flag(p)
        p.add_argument("--planning-problem", type=int, metavar="ID",
                       help="CommonRoad scenario: the planning problem driven (default: the file's first)")
        p.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="where the supervisor's router listens")
        p.add_argument("--namespace", default="ego", help="vehicle namespace")
        p.add_argument("--log-dir", type=Path, help="service logs (default: a temporary folder, which `fcp run`/`fcp demo` remove after a drive that passed)")
        p.add_argument("--run-id", metavar="ID", default=None,
                       help="this run's id, given to every service it starts (default: a new one, "
                       "<UTC start>-<6 hex digits>)")
        if name == "up":  # the mushr backend's flags (see `fcp service vehicle_bridge --help`)
            p.add_argument("--ros", choices=("1", "2"), default="1", help="mushr: ROS 1 or ROS 2 car bridge")
            p.add_argument("--car-name", default="car", help="mushr: the ego car's ROS name")
            p.add_argument("--obstacle-cars", default="", metavar="car2,car3", help="mushr: the other cars")
        if name == "demo":
            p.add_argument("--foxglove", type=int, nargs="?", const=FOXGLOVE_PORT, default=None, metavar="PORT",
                           help=f"serve the scene and telemetry live to Foxglove on ws://127.0.0.1:PORT "
                           f"(default port {FOXGLOVE_PORT})")
        else:
            p.add_argument("--foxglove", type=int, default=None, metavar="PORT",
                           help="serve the scene and telemetry live to Foxglove on ws://127.0.0.1:PORT")
        p.add_argument("--guard", type=positive_float, default=30.0, metavar="S",
                       help="sim clock: a stage that does not answer a step within S wall seconds ends the drive "
                       "with an error naming it (default 30)")
        if name == "run":
            p.add_argument("--pause-at", type=float, default=None, metavar="T",
                           help="sim clock: pause at T [s] of simulated time until resumed (`fcp bench swap`)")
            p.add_argument("--report", required=True, metavar="JSON", help="write the run report here")
            p.add_argument("--plot", metavar="PNG", help="write a figure of the run")
            p.add_argument("--record", type=Path, metavar="L.mcap", help="record every message into this MCAP file")
        if name == "demo":
            p.add_argument("--out", type=Path, default=Path("."), help="folder for demo.png, demo.json, demo.mcap")
        p.set_defaults(run={"up": run_up, "run": run_run, "demo": run_demo}[name])

    p = sub.add_parser("status", help="live services (each instance), pids, rates and counters; of one run with --run-id")
    add_zenoh_args(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--timeout", type=float, default=1.0, help="query timeout [s]")
    p.add_argument("--service", metavar="NAME", help="only this service; exit 1 when it is not alive (healthchecks)")
    p.set_defaults(run=run_status)


def run_service(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"services.{args.name}.node")
    return int(module.main(args.args) or 0)


def _wait_for_signal() -> None:
    done = StopRequest()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, done.on_signal)
    done.wait()


def run_router(args: argparse.Namespace) -> int:
    # No --listen: a config file's endpoints (router.json5 listens on tcp/[::]:7447), else loopback.
    listen = args.listen or ([] if args.zenoh_config else ["tcp/127.0.0.1:7447"])
    try:
        router = open_router(listen, args.zenoh_config)
    except TransportError as err:
        raise UsageError(str(err)) from None
    where = ", ".join(listen) if listen else f"the endpoints of {args.zenoh_config}"
    print(f"router listening on {where}", flush=True)
    try:
        _wait_for_signal()
    finally:
        router.close()
    return 0


def resolve_clock(args: argparse.Namespace, verb: str) -> None:
    """`args.clock` and `args.time_scale` as the bridge is to run them (the verb's defaults; mushr: wall)."""
    if args.bridge == "mushr":
        if args.clock == "sim":
            raise UsageError("--clock sim: the mushr backend drives a real car, on the wall clock")
        args.clock = "wall"
    args.clock = args.clock or CLOCK_DEFAULTS[verb]
    if args.time_scale is None and (args.clock == "wall" or verb != "run"):
        args.time_scale = 1.0
    if args.clock == "wall" and getattr(args, "pause_at", None) is not None:
        raise UsageError("--pause-at: only under --clock sim")


def _specs(args: argparse.Namespace, report: Path | None, plot: Path | None,
           record: Path | None = None) -> list[ServiceSpec]:
    bridge = ["--bridge", args.bridge, "--scenario", str(args.scenario), "--clock", args.clock,
              "--guard", str(args.guard)]
    if args.time_scale is not None:
        bridge += ["--time-scale", str(args.time_scale)]
    if getattr(args, "pause_at", None) is not None:
        bridge += ["--pause-at", str(args.pause_at)]
    if args.bridge == "mushr":
        bridge = ["--bridge", "mushr", "--scenario", str(args.scenario), "--ros", args.ros,
                  "--car-name", args.car_name, "--obstacle-cars", args.obstacle_cars]
    if args.seed is not None:
        bridge += ["--seed", str(args.seed)]
    if args.bridge == "sim":
        bridge += ["--prediction", args.prediction]
    if report:
        bridge += ["--report", str(report)]
    if plot:
        bridge += ["--plot", str(plot)]
    extra = {"vehicle_bridge": bridge, "decision": ["--policy", args.policy] if args.policy else []}
    foxglove = getattr(args, "foxglove", None)
    rec_args = ([str(record)] if record else []) + (["--foxglove", str(foxglove)] if foxglove is not None else [])
    recorder = [ServiceSpec(RECORDER, rec_args, first=True, restart=False)] if rec_args else []
    if args.clock == "sim" and args.bridge == "sim":
        from services.vehicle_bridge.lockstep import STAGES  # here: `fcp status` loads no planning library

        # the first step waits for the recorder too, so the log holds the drive from its first message
        bridge += ["--lockstep-stages", ",".join((*STAGES, RECORDER) if recorder else STAGES)]
    # a restarted lockstep bridge would start the drive over: its failure ends the run instead
    restart = {"vehicle_bridge": not (args.clock == "sim" and args.bridge == "sim")}
    return recorder + [ServiceSpec(name, extra.get(name, []), restart=restart.get(name, True)) for name in PIPELINE]


def _supervisor(args: argparse.Namespace, report: Path | None, plot: Path | None,
                record: Path | None = None) -> Supervisor:
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="fcp-logs-"))
    try:
        return Supervisor(_specs(args, report, plot, record), endpoint=args.endpoint, namespace=args.namespace,
                          log_dir=log_dir, run_id=args.run_id)
    except ValueError as err:  # a --run-id that is no key chunk
        raise UsageError(f"--run-id: {err}") from None


def _load_scenario(args: argparse.Namespace) -> Scenario:
    """The scenario; a CommonRoad file is converted once here and its JSON handed to the services."""
    scenario = scenario_arg(args.scenario, args.planning_problem)
    if Path(args.scenario).suffix.lower() == ".xml":
        converted = Path(tempfile.mkdtemp(prefix="fcp-scenario-")) / f"{Path(args.scenario).stem}.json"
        converted.write_text(scenario.model_dump_json(indent=1, exclude_none=True))
        args.scenario = str(converted)
    return scenario


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def run_up(args: argparse.Namespace) -> int:
    resolve_clock(args, "up")
    _load_scenario(args)
    try:
        with _supervisor(args, None, None) as sup:
            ok = sup.wait_alive(timeout=60.0)
            print(("all services up" if ok else "some services did not come up") +
                  f" on {args.endpoint} (namespace {args.namespace}, run {sup.run_id}); logs in {sup.log_dir}; "
                  "Ctrl-C stops",
                  flush=True)
            if args.foxglove is not None:
                print(_foxglove_hint(args.foxglove), flush=True)
            _wait_for_signal()
    except TransportError as err:
        raise UsageError(str(err)) from None
    return 0


def _foxglove_hint(port: int) -> str:
    return (f"Foxglove live view on ws://127.0.0.1:{port} (Open connection → Foxglove WebSocket; "
            f"layout: deploy/foxglove/fcp-layout.json)")


def _counters(d: DiagnosticsMsg, final: bool) -> dict[str, Any]:
    """A service's entry of the run report from one Diagnostics (`final`: its last, sent at exit)."""
    return {"pid": d.pid, "instance": d.instance, "published": d.published, "received": d.received,
            "rejected": d.rejected, "rejected_by_key": dict(d.rejected_by_key), "dropped": d.dropped,
            "dropped_by_key": dict(d.dropped_by_key), "final": final}


def _service_stats(sup: Supervisor) -> dict[str, dict[str, Any]]:
    """Each service's counters now (status queries), of this run only."""
    return {d.service: _counters(d, final=False) for d in query_status(sup.session, sup.namespace, timeout=2.0)
            if d.header.run == sup.run_id}


class _FinalDiagnostics:
    """The newest Diagnostics of each service instance of this run; an instance publishes its final counters
    as it closes (state "closing"), a replaced governor during the run. Another run's are not taken."""

    def __init__(self, sup: Supervisor):
        self.run_id = sup.run_id
        self.latest: dict[tuple[str, str], DiagnosticsMsg] = {}
        self._lock = threading.Lock()
        self._sub = sup.session.declare_subscriber(topics.diag_all(sup.namespace), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            d = decode(sample.payload.to_bytes(), DiagnosticsMsg)
        except DecodeError:
            return
        if d.header.run != self.run_id:
            return
        with self._lock:
            old = self.latest.get((d.service, d.instance))
            if old is None or d.header.stamp_ns >= old.header.stamp_ns:
                self.latest[(d.service, d.instance)] = d

    def closed(self, names: list[str] | tuple[str, ...], timeout: float) -> dict[str, list[DiagnosticsMsg]]:
        """The last Diagnostics of every instance of each of `names`, oldest first, once its newest instance
        closed (state "closing"; an instance killed earlier sent none, its last is kept) — waiting up to
        `timeout` [s]; a name whose newest instance did not close is left out."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                by_name: dict[str, list[DiagnosticsMsg]] = {}
                for (service, _), d in self.latest.items():
                    if service in names:
                        by_name.setdefault(service, []).append(d)
            ordered = {n: sorted(ds, key=lambda d: d.header.stamp_ns) for n, ds in by_name.items()}
            done = {n: ds for n, ds in ordered.items() if ds[-1].state == "closing"}
            if len(done) == len(names) or time.monotonic() > deadline:
                return done
            time.sleep(0.02)

    def close(self) -> None:
        self._sub.undeclare()


def _summed(ds: list[DiagnosticsMsg]) -> dict[str, Any]:
    """One service's entry from the final Diagnostics of its instances (a governor and its replacements):
    the counters summed, the pid and instance of the last one."""
    entry = _counters(ds[-1], final=all(d.state == "closing" for d in ds))
    for k in ("published", "received", "rejected", "dropped"):
        entry[k] = sum(getattr(d, k) for d in ds)
    for k in ("rejected_by_key", "dropped_by_key"):
        keys = sorted({key for d in ds for key in getattr(d, k)})
        entry[k] = {key: sum(getattr(d, k).get(key, 0) for d in ds) for key in keys}
    entry["instances"] = len(ds)
    return entry


def distributed_run(args: argparse.Namespace, report_path: Path, plot: Path | None,
                    record: Path | None = None) -> dict[str, Any]:
    """Up (the recorder first when recording), wait for the scenario's end (the bridge writes its
    report), stop the pipeline, then the recorder (which drains its queue and finishes the file), and
    report each service's final counters — its last Diagnostics, sent as it closed — beside what the
    recorder holds (per key, and per publishing service: equal to that service's `published`)."""
    scenario = _load_scenario(args)
    tmp_report = Path(tempfile.mkdtemp(prefix="fcp-run-")) / "bridge-report.json"
    # the wall clock's drive takes its simulated time; the sim clock's as long as the stages take, each step
    # guarded by the bridge (--guard), so no budget: a stalled stage ends the drive with an error naming it
    budget = scenario.time_limit / args.time_scale + 90.0 if args.clock == "wall" else math.inf
    try:
        with _supervisor(args, tmp_report, plot, record) as sup:
            final = _FinalDiagnostics(sup)
            if not sup.wait_alive(timeout=60.0):
                raise UsageError(f"services did not come up; see the logs in {sup.log_dir}")
            print(f"run {sup.run_id}: services up on {sup.endpoint} (namespace {sup.namespace})", flush=True)
            if getattr(args, "foxglove", None) is not None:
                print(_foxglove_hint(args.foxglove), flush=True)
            start = time.monotonic()
            while not tmp_report.exists():
                elapsed = time.monotonic() - start
                if elapsed > budget:
                    raise UsageError(f"no scenario end after {budget:.0f} s; see the logs in {sup.log_dir}")
                code = sup.exit_code("vehicle_bridge")
                if code is not None and not tmp_report.exists():
                    raise UsageError(f"the vehicle bridge exited with {code} before the scenario's end; see "
                                     f"{sup.log_dir}/vehicle_bridge.log")
                if sys.stderr.isatty():
                    print(f"\rrun {scenario.name}: {elapsed:5.1f} s", end="", file=sys.stderr)
                time.sleep(0.2)
            if sys.stderr.isatty():
                print(file=sys.stderr)
            wall = time.monotonic() - start
            time.sleep(0.3)  # let the bridge finish writing (it writes the file atomically, then the plot)
            report = json.loads(tmp_report.read_text())
            stats = _service_stats(sup)  # the fallback for a service whose last Diagnostics does not come
            pids, restarts = sup.pids(), sup.restarts()
            sup.terminate(PIPELINE)  # nothing publishes any more: the final counters are exact
            sup.terminate([RECORDER])  # drains what it queued and finishes the file
            names = (*PIPELINE, RECORDER) if RECORDER in pids else PIPELINE
            # the wait ends as soon as every service's last Diagnostics says closing; 3 s missed a governor's
            # in a clean-clone CI (its report fell back to the live counters, `final` false)
            for name, ds in final.closed(names, timeout=STOP_GRACE).items():
                stats[name] = _summed(ds)
            final.close()
            run_id, log_dir = sup.run_id, sup.log_dir
    except (TransportError, RuntimeError) as err:  # RuntimeError: the recorder did not come up
        raise UsageError(str(err)) from None
    finally:
        shutil.rmtree(tmp_report.parent, ignore_errors=True)  # the bridge's report only: read, or never written
    report["run_id"] = run_id
    report["wall_time"] = round(wall, 3)  # [s] from the services up to the drive's end
    report["services"] = {name: _entry(stats.get(name, {}), pids.get(name), restarts.get(name, 0))
                          for name in PIPELINE}
    # the services' logs in a temporary folder (no --log-dir) go with a drive that passed; a failed one keeps them
    assert log_dir is not None  # _supervisor gives every run a log folder
    if args.log_dir is None and report["passed"]:
        shutil.rmtree(log_dir, ignore_errors=True)
        report["logs"] = None
    else:
        report["logs"] = str(log_dir)
    if record is not None:
        rec = {**_entry(stats.get(RECORDER, {}), pids.get(RECORDER), restarts.get(RECORDER, 0)), **_recorded(record)}
        rec["rejected"] += rec["recorded_rejected"]  # another run's messages, and the invalid kept in the file
        report["services"][RECORDER] = rec
    strict_json.write(report_path, report)
    return report


def _entry(stats: dict[str, Any], pid: int | None, restarts: int) -> dict[str, Any]:
    return {"pid": stats.get("pid", pid), "published": stats.get("published", 0),
            "received": stats.get("received", 0), "rejected": stats.get("rejected", 0),
            "rejected_by_key": stats.get("rejected_by_key", {}), "dropped": stats.get("dropped", 0),
            "dropped_by_key": stats.get("dropped_by_key", {}), "final": stats.get("final", False),
            "instances": stats.get("instances", 1), "restarts": restarts}


def _recorded(record: Path) -> dict[str, Any]:
    """What the recorder's finished file holds: messages per key, and per publishing service (which
    equals that service's `published` when nothing was lost), and per service the messages missing between
    those recorded (`RecordedCounts.missing_by_source`: dropped on the way)."""
    try:
        counts = recorded_counts(read_log(record))
    except LogError as err:
        raise UsageError(f"the recording is unreadable: {err}") from None
    return {"file": str(record), "recorded": counts.by_key, "recorded_by_source": counts.by_source,
            "missing_by_source": counts.missing_by_source, "recorded_rejected": counts.rejected}


def summary_line(report: dict[str, Any]) -> str:
    """The run report (`RunReport` as JSON) as the summary `fcp run`/`fcp demo` print."""
    m = report["metrics"]
    ps = report["planner_stats"]
    clock = f", {report['clock']} clock" if report.get("clock") else ""
    return (f"{report['scenario']} [{report['planner']}, distributed{clock}]: "
            f"{'passed' if report['passed'] else 'FAILED'} "
            f"collision={report['collision']} left_road={report['left_road']} "
            f"completion={fmt_num(report['completion_time'], '.2f')} s  cycles={ps['cycles']} "
            + (f"drove {report['duration']:.2f} s in {report['wall_time']:.2f} s of wall time "
               f"({report['wall_time'] / report['duration']:.2f}× real time)  "
               if report.get("wall_time") and report.get("duration") else "")
            + f"perception→path p50={ps['plan_ms_p50']:.1f} ms max={ps['plan_ms_max']:.1f} ms  "
            f"max Δyaw={m['max_delta_yaw']:.3f} rad  min obstacle distance={m['min_obstacle_distance']:.2f} m"
            + (f"\n  error: {report['error']}" if report.get("error") else "")
            + (f"\n  {CollisionEvent.model_validate(report['first_collision']).describe()}"
               if report.get("first_collision") else "")
            + (f"\n  the services' logs: {report['logs']}" if report.get("logs") else ""))


def _sigterm_interrupts() -> None:
    """SIGTERM ends `fcp run`/`fcp demo` as Ctrl-C does: the KeyboardInterrupt unwinds the supervisor's
    `with`, which stops every service of the run (Python's default would exit without stopping them)."""

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


def run_run(args: argparse.Namespace) -> int:
    _sigterm_interrupts()
    die_with_parent()  # `fcp run` started by a bench (`fcp bench swap`) ends with it, however the bench ends
    resolve_clock(args, "run")
    record = Path(args.record) if args.record else None
    ids = _planning_problems(args)
    if len(ids) > 1:  # a CommonRoad file's every planning problem, one drive each, as `fcp sim` drives them
        return _run_problems(args, ids, record)
    report = distributed_run(args, Path(args.report), Path(args.plot) if args.plot else None, record)
    print(summary_line(report))
    if record is not None:
        print(f"recorded {sum(report['services'][RECORDER]['recorded'].values())} messages to {record}")
        _warn_missing(report)
    return 0 if report["passed"] else 1


def _planning_problems(args: argparse.Namespace) -> list[int]:
    """The planning problems a CommonRoad file's drive covers: the one named, else every one; [] for JSON."""
    if Path(args.scenario).suffix.lower() != ".xml" or args.planning_problem is not None:
        return []
    try:
        from common import commonroad
    except ImportError:
        return []  # the conversion says what is missing
    try:
        return commonroad.planning_problem_ids(args.scenario)
    except ValueError:
        return []  # ScenarioError: the conversion names the file and field


def _run_problems(args: argparse.Namespace, ids: list[int], record: Path | None) -> int:
    """Each planning problem driven by its own stack, in id order; the report `ProblemSetReport`'s layout (as
    `fcp sim` writes it, without CommonRoad's verdict): each drive's report by its id. --plot and --record
    write one file per problem, P.<id>.png and R.<id>.mcap."""
    reports: dict[str, dict[str, Any]] = {}
    for pid in ids:
        one = argparse.Namespace(**{**vars(args), "planning_problem": pid})
        print(f"planning problem {pid} ({len(reports) + 1} of {len(ids)})", flush=True)
        plot, rec = (None if p is None else p.with_name(f"{p.stem}.{pid}{p.suffix}")
                     for p in (Path(args.plot) if args.plot else None, record))
        tmp = Path(tempfile.mkdtemp(prefix="fcp-run-problem-")) / "report.json"
        try:
            reports[str(pid)] = distributed_run(one, tmp, plot, rec)
        finally:
            shutil.rmtree(tmp.parent, ignore_errors=True)
        print(summary_line(reports[str(pid)]))
    passed = all(r["passed"] for r in reports.values())
    first = reports[str(ids[0])]
    strict_json.write(Path(args.report), {"scenario": first["scenario"], "passed": passed,
                                          "planning_problems": reports, "commonroad": None})
    return 0 if passed else 1


def _warn_missing(report: dict[str, Any]) -> None:
    """One line when messages were dropped between their publisher and the recorder (seq gaps)."""
    missing = {name: n for name, n in report["services"][RECORDER]["missing_by_source"].items() if n}
    if missing:
        print("fcp: warning: the recording misses messages dropped on the way to the recorder (gaps in their "
              f"seq): {', '.join(f'{name} {n}' for name, n in missing.items())}", file=sys.stderr)


def run_demo(args: argparse.Namespace) -> int:
    _sigterm_interrupts()
    resolve_clock(args, "demo")
    args.out.mkdir(parents=True, exist_ok=True)
    png, report_path, log = args.out / "demo.png", args.out / "demo.json", args.out / "demo.mcap"
    pace = (f"real time ×{args.time_scale:g}" if args.clock == "wall" else
            f"simulated time, lockstep, at most ×{args.time_scale:g} real time")
    print(f"fcp demo: {Path(args.scenario).name} with every stage as its own process over Zenoh "
          f"({args.endpoint}), simulated car, {pace}", flush=True)
    report = distributed_run(args, report_path, png, log)
    print(summary_line(report))
    for name, s in report["services"].items():
        print(f"  {name:16s} pid {s['pid']:>7}  published {s['published']:>6}  received {s['received']:>6}  "
              f"rejected {s['rejected']}")
    _warn_missing(report)
    print(f"wrote {png}, {report_path} and {log} (open it in Foxglove; `fcp inspect {log}`)")
    return 0 if report["passed"] else 1


def _governors(session: zenoh.Session, settings: ZenohSettings, alive: list[topics.AliveKey],
               args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Each live decision instance's policy, role and epoch (its `policy` admin answer, as `fcp swap` reads it)."""
    if not any(a.service == "decision" for a in alive):
        return {}
    states, _ = governor_states(session, settings.namespace, timeout=args.timeout, run_id=settings.run_id)
    return {str(g["instance"]): {k: g.get(k) for k in ("policy", "role", "epoch")} for g in states}


def run_status(args: argparse.Namespace) -> int:
    settings = ZenohSettings.from_args(args)
    try:
        session = open_session(settings)
    except TransportError as err:
        raise UsageError(str(err)) from None
    try:
        alive = list_alive(session, settings.namespace, timeout=args.timeout)
        diags = {(d.service, d.instance): d
                 for d in query_status(session, settings.namespace, timeout=args.timeout, run_id=settings.run_id)}
        governors = _governors(session, settings, alive, args) if args.service in (None, "decision") else {}
    finally:
        session.close()
    instances: list[dict[str, Any]] = []
    for a in alive:
        d = diags.get((a.service, a.instance))
        if settings.run_id and d is None:
            continue  # another run's: it refused the status query of this run
        if args.service is not None and a.service != args.service:
            continue
        instances.append({
            "service": a.service, "instance": a.instance, "pid": d.pid if d else None,
            "run_id": d.header.run if d else None, "alive": True,
            "published": d.published if d else 0, "received": d.received if d else 0,
            "rejected": d.rejected if d else 0, "rates_hz": dict(d.rates_hz) if d else {},
            **(governors.get(a.instance, {}) if a.service == "decision" else {}),
        })
    # by name, the first instance of each (a replacement governor beside the old one: both in `instances`)
    services: dict[str, dict[str, Any]] = {}
    for i in instances:
        services.setdefault(i["service"], {k: v for k, v in i.items() if k != "service"})
    if args.json:
        print(strict_json.dumps({"services": services, "instances": instances}))
    else:
        if not instances:
            what = "services" if args.service is None else f"{args.service} service"
            print(f"no live {what} in namespace {settings.namespace}")
        for s in instances:
            rates = ", ".join(f"{k.split('/')[-1]} {v:.1f} Hz" for k, v in s["rates_hz"].items())
            governs = f"  {s['role']}, policy {s['policy']}, epoch {s['epoch']}" if "policy" in s else ""
            print(f"{s['service']:16s} {s['instance']:24s} run {s['run_id'] or '-'}  pid {s['pid']}  "
                  f"pub {s['published']}  rx {s['received']}  rejected {s['rejected']}  {rates}{governs}")
    return 1 if args.service is not None and not services else 0
