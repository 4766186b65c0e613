"""The distributed verbs, parse and print: `fcp service`, `fcp router`, `fcp up`, `fcp run`, `fcp demo`, `fcp status`
(the run itself: launch/run.py)."""

from __future__ import annotations

import argparse
import importlib
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

import zenoh

from cli.commands import UsageError, add_prediction_flag, fmt_num
from common import strict_json, topics
from common.metrics import CollisionEvent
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
from launch.run import RunRequest, distributed_run, per_problem, planning_problems, scenario_for_services, supervisor
from launch.supervisor import RECORDER, SERVICES, Supervisor
from nodekit.flags import positive_number
from nodekit.serving import die_with_parent
from remote.swap import governor_states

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
        p.add_argument("--time-scale", type=positive_number, default=None, metavar="X",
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
        p.add_argument("--guard", type=positive_number, default=30.0, metavar="S",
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


def run_request(args: argparse.Namespace, scenario: Path) -> RunRequest:
    """The run the flags describe (resolved by `resolve_clock`), its bridge reading `scenario`."""
    return RunRequest(
        scenario=scenario, bridge=args.bridge, clock=args.clock, time_scale=args.time_scale, guard=args.guard,
        pause_at=getattr(args, "pause_at", None), seed=args.seed, prediction=args.prediction, policy=args.policy,
        foxglove=getattr(args, "foxglove", None), endpoint=args.endpoint, namespace=args.namespace,
        log_dir=args.log_dir, run_id=args.run_id, ros=getattr(args, "ros", "1"),
        car_name=getattr(args, "car_name", "car"), obstacle_cars=getattr(args, "obstacle_cars", ""))


def _drive(args: argparse.Namespace, report: Path, plot: Path | None, record: Path | None,
           planning_problem: int | None) -> dict[str, Any]:
    """One distributed drive of the flags' scenario (one planning problem of a CommonRoad file), printed as
    it goes: the services up, the Foxglove hint, the drive's wall time on a terminal."""
    scenario, path = scenario_for_services(args.scenario, planning_problem)

    def up(sup: Supervisor) -> None:
        print(f"run {sup.run_id}: services up on {sup.endpoint} (namespace {sup.namespace})", flush=True)
        if args.foxglove is not None:
            print(_foxglove_hint(args.foxglove), flush=True)

    def progress(elapsed: float) -> None:
        if sys.stderr.isatty():
            print(f"\rrun {scenario.name}: {elapsed:5.1f} s", end="", file=sys.stderr)

    try:
        return distributed_run(run_request(args, path), scenario, report, plot, record, on_up=up, progress=progress)
    finally:
        if sys.stderr.isatty():
            print(file=sys.stderr)


def run_up(args: argparse.Namespace) -> int:
    resolve_clock(args, "up")
    _, path = scenario_for_services(args.scenario, args.planning_problem)
    try:
        with supervisor(run_request(args, path), None, None) as sup:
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
    ids = planning_problems(args.scenario, args.planning_problem)
    if len(ids) > 1:  # a CommonRoad file's every planning problem, one drive each, as `fcp sim` drives them
        return _run_problems(args, ids, record)
    report = _drive(args, Path(args.report), Path(args.plot) if args.plot else None, record, args.planning_problem)
    print(summary_line(report))
    if record is not None:
        print(f"recorded {sum(report['services'][RECORDER]['recorded'].values())} messages to {record}")
        _warn_missing(report)
    return 0 if report["passed"] else 1


def _run_problems(args: argparse.Namespace, ids: list[int], record: Path | None) -> int:
    """Each planning problem driven by its own stack, in id order; the report `ProblemSetReport`'s layout (as
    `fcp sim` writes it, without CommonRoad's verdict): each drive's report by its id. --plot and --record
    write one file per problem, P.<id>.png and R.<id>.mcap."""
    reports: dict[str, dict[str, Any]] = {}
    for pid in ids:
        print(f"planning problem {pid} ({len(reports) + 1} of {len(ids)})", flush=True)
        tmp = Path(tempfile.mkdtemp(prefix="fcp-run-problem-")) / "report.json"
        try:
            reports[str(pid)] = _drive(args, tmp, per_problem(Path(args.plot) if args.plot else None, pid),
                                       per_problem(record, pid), pid)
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
    report = _drive(args, report_path, png, log, args.planning_problem)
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
