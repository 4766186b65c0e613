"""One distributed run: the services' command lines from a `RunRequest`, the supervisor, the drive to the
scenario's end, and the report — the bridge's drive report with each service's final counters beside what the
recorder holds. `fcp run`, `fcp demo` and `fcp up` (cli/commands/run.py) parse into a request and print."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import strict_json
from common.messages import DiagnosticsMsg
from common.scenario import Scenario
from common.transport import DiagnosticsWatch, RunObserver, TransportError, query_status
from common.usage import UsageError, scenario_arg
from launch.supervisor import PIPELINE, RECORDER, STOP_GRACE, ServiceSpec, Supervisor
from services.recorder.log import LogError, read_log
from services.recorder.summary import recorded_counts

Counters = dict[str, Any]


@dataclass(frozen=True)
class RunRequest:
    """What one distributed run is: the scenario the bridge drives, its backend and clock, the stages' flags,
    and where the run's router and logs are."""

    scenario: Path  # a scenario JSON file (a CommonRoad file is converted first: `scenario_for_services`)
    bridge: str = "sim"  # sim | mushr
    clock: str = "sim"  # sim (lockstep) | wall
    time_scale: float | None = None  # [-] simulated seconds per wall second (sim clock: at most; None: no cap)
    guard: float = 30.0  # [s] sim clock: a stage silent on a step this long ends the drive
    pause_at: float | None = None  # [s] sim clock: pause at this simulated time until resumed
    seed: int | None = None  # perception-noise seed (None: the scenario's)
    prediction: str = "cv"  # cv | recorded
    policy: str | None = None  # the decision policy (None: the config's)
    foxglove: int | None = None  # the recorder's live-view port (None: no live view)
    endpoint: str = "tcp/127.0.0.1:7447"  # where the supervisor's router listens
    namespace: str = "ego"
    log_dir: Path | None = None  # the services' logs (None: a temporary folder)
    run_id: str | None = None  # None: a new one
    ros: str = "1"  # mushr: ROS 1 or 2 car bridge
    car_name: str = "car"  # mushr: the ego car's ROS name
    obstacle_cars: str = ""  # mushr: the other cars, comma-separated

    @property
    def lockstep(self) -> bool:
        return self.clock == "sim" and self.bridge == "sim"


def scenario_for_services(path: str | Path, planning_problem: int | None) -> tuple[Scenario, Path]:
    """The scenario and the JSON file the services read: a CommonRoad file converted once, here."""
    scenario = scenario_arg(str(path), planning_problem)
    if Path(path).suffix.lower() != ".xml":
        return scenario, Path(path)
    converted = Path(tempfile.mkdtemp(prefix="fcp-scenario-")) / f"{Path(path).stem}.json"
    converted.write_text(scenario.model_dump_json(indent=1, exclude_none=True))
    return scenario, converted


def service_specs(req: RunRequest, report: Path | None, plot: Path | None,
                  record: Path | None = None) -> list[ServiceSpec]:
    """Each service's command line: the recorder first when it records or serves the live view."""
    bridge = ["--bridge", req.bridge, "--scenario", str(req.scenario), "--clock", req.clock, "--guard", str(req.guard)]
    if req.time_scale is not None:
        bridge += ["--time-scale", str(req.time_scale)]
    if req.pause_at is not None:
        bridge += ["--pause-at", str(req.pause_at)]
    if req.bridge == "mushr":
        bridge = ["--bridge", "mushr", "--scenario", str(req.scenario), "--ros", req.ros,
                  "--car-name", req.car_name, "--obstacle-cars", req.obstacle_cars]
    if req.seed is not None:
        bridge += ["--seed", str(req.seed)]
    if req.bridge == "sim":
        bridge += ["--prediction", req.prediction]
    if report:
        bridge += ["--report", str(report)]
    if plot:
        bridge += ["--plot", str(plot)]
    extra = {"vehicle_bridge": bridge, "decision": ["--policy", req.policy] if req.policy else []}
    rec_args = ([str(record)] if record else []) + (["--foxglove", str(req.foxglove)] if req.foxglove is not None
                                                    else [])
    recorder = [ServiceSpec(RECORDER, rec_args, first=True, restart=False)] if rec_args else []
    if req.lockstep:
        from services.vehicle_bridge.lockstep import STAGES  # here: `fcp status` loads no planning library

        # the first step waits for the recorder too, so the log holds the drive from its first message
        bridge += ["--lockstep-stages", ",".join((*STAGES, RECORDER) if recorder else STAGES)]
    # a restarted lockstep bridge would start the drive over: its failure ends the run instead
    restart = {"vehicle_bridge": not req.lockstep}
    return recorder + [ServiceSpec(name, extra.get(name, []), restart=restart.get(name, True)) for name in PIPELINE]


def supervisor(req: RunRequest, report: Path | None, plot: Path | None, record: Path | None = None) -> Supervisor:
    """The run's supervisor (not started): its services, router endpoint, namespace, logs and run id."""
    log_dir = req.log_dir or Path(tempfile.mkdtemp(prefix="fcp-logs-"))
    try:
        return Supervisor(service_specs(req, report, plot, record), endpoint=req.endpoint, namespace=req.namespace,
                          log_dir=log_dir, run_id=req.run_id)
    except ValueError as err:  # a --run-id that is no key chunk
        raise UsageError(f"--run-id: {err}") from None


def _counters(d: DiagnosticsMsg, final: bool) -> Counters:
    """A service's entry of the run report from one Diagnostics (`final`: its last, sent at exit)."""
    return {"pid": d.pid, "instance": d.instance, "published": d.published, "received": d.received,
            "rejected": d.rejected, "rejected_by_key": dict(d.rejected_by_key), "dropped": d.dropped,
            "dropped_by_key": dict(d.dropped_by_key), "final": final}


def _service_stats(sup: Supervisor) -> dict[str, Counters]:
    """Each service's counters now (status queries), of this run only."""
    return {d.service: _counters(d, final=False) for d in query_status(sup.session, sup.namespace, timeout=2.0)
            if d.header.run == sup.run_id}


def _summed(ds: list[DiagnosticsMsg]) -> Counters:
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


def _entry(stats: Counters, pid: int | None, restarts: int) -> Counters:
    return {"pid": stats.get("pid", pid), "published": stats.get("published", 0),
            "received": stats.get("received", 0), "rejected": stats.get("rejected", 0),
            "rejected_by_key": stats.get("rejected_by_key", {}), "dropped": stats.get("dropped", 0),
            "dropped_by_key": stats.get("dropped_by_key", {}), "final": stats.get("final", False),
            "instances": stats.get("instances", 1), "restarts": restarts}


def _recorded(record: Path) -> Counters:
    """What the recorder's finished file holds: messages per key, and per publishing service (which
    equals that service's `published` when nothing was lost), and per service the messages missing between
    those recorded (`RecordedCounts.missing_by_source`: dropped on the way)."""
    try:
        counts = recorded_counts(read_log(record))
    except LogError as err:
        raise UsageError(f"the recording is unreadable: {err}") from None
    return {"file": str(record), "recorded": counts.by_key, "recorded_by_source": counts.by_source,
            "missing_by_source": counts.missing_by_source, "recorded_rejected": counts.rejected}


def distributed_run(req: RunRequest, scenario: Scenario, report_path: Path, plot: Path | None,
                    record: Path | None = None, on_up: Callable[[Supervisor], None] = lambda sup: None,
                    progress: Callable[[float], None] = lambda elapsed: None) -> dict[str, Any]:
    """Up (the recorder first when recording), wait for the scenario's end (the bridge writes its
    report), stop the pipeline, then the recorder (which drains its queue and finishes the file), and
    report each service's final counters — its last Diagnostics, sent as it closed — beside what the
    recorder holds (per key, and per publishing service: equal to that service's `published`). `on_up` is
    told once the services are up, `progress` the wall seconds since, every 0.2 s."""
    tmp_report = Path(tempfile.mkdtemp(prefix="fcp-run-")) / "bridge-report.json"
    # the wall clock's drive takes its simulated time; the sim clock's as long as the stages take, each step
    # guarded by the bridge (--guard), so no budget: a stalled stage ends the drive with an error naming it
    budget = scenario.time_limit / (req.time_scale or 1.0) + 90.0 if req.clock == "wall" else math.inf
    try:
        with supervisor(req, tmp_report, plot, record) as sup:
            observer = RunObserver(sup.session, sup.run_id)
            final = DiagnosticsWatch(observer, sup.namespace)  # this run's: each instance's last, the final ones
            if not sup.wait_alive(timeout=60.0):
                raise UsageError(f"services did not come up; see the logs in {sup.log_dir}")
            on_up(sup)
            start = time.monotonic()
            while not tmp_report.exists():
                elapsed = time.monotonic() - start
                if elapsed > budget:
                    raise UsageError(f"no scenario end after {budget:.0f} s; see the logs in {sup.log_dir}")
                code = sup.exit_code("vehicle_bridge")
                if code is not None and not tmp_report.exists():
                    raise UsageError(f"the vehicle bridge exited with {code} before the scenario's end; see "
                                     f"{sup.log_dir}/vehicle_bridge.log")
                progress(elapsed)
                time.sleep(0.2)
            wall = time.monotonic() - start
            time.sleep(0.3)  # let the bridge finish writing (it writes the file atomically, then the plot)
            report: dict[str, Any] = json.loads(tmp_report.read_text())
            stats = _service_stats(sup)  # the fallback for a service whose last Diagnostics does not come
            pids, restarts = sup.pids(), sup.restarts()
            sup.terminate(PIPELINE)  # nothing publishes any more: the final counters are exact
            sup.terminate([RECORDER])  # drains what it queued and finishes the file
            names = (*PIPELINE, RECORDER) if RECORDER in pids else PIPELINE
            # the wait ends as soon as every service's last Diagnostics says closing; 3 s missed a governor's
            # in a clean-clone CI (its report fell back to the live counters, `final` false)
            for name, ds in final.closed(names, timeout=STOP_GRACE).items():
                stats[name] = _summed(ds)
            observer.close()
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
    if req.log_dir is None and report["passed"] and log_dir is not None:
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


def planning_problems(scenario: str | Path, chosen: int | None) -> list[int]:
    """The planning problems a CommonRoad file's drive covers: the one named, else every one; [] for JSON."""
    if Path(scenario).suffix.lower() != ".xml" or chosen is not None:
        return []
    try:
        from common import commonroad
    except ImportError:
        return []  # the conversion says what is missing
    try:
        return commonroad.planning_problem_ids(str(scenario))
    except ValueError:
        return []  # ScenarioError: the conversion names the file and field


def per_problem(path: Path | None, problem: int) -> Path | None:
    """The file of one planning problem's drive: P.<id>.png, R.<id>.mcap."""
    return None if path is None else path.with_name(f"{path.stem}.{problem}{path.suffix}")

