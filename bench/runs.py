"""Closed-loop runs for the experiments: one job = one scenario × planner × seeds, run in parallel.

`fcp bench compare` and `fcp bench montecarlo` describe their runs as `Job`s; `run_jobs` runs
them on a process pool (one process per core by default) with a progress bar on stderr and
hands back `RunResult`s in job order. Each job times every planning call itself, so the
runtime is the same measurement for FCP and the baselines.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from bench.baselines import make_planner
from bench.rests import BandRest, band_rest

ROOT = Path(__file__).resolve().parents[1]
from common.metrics import RunReport
from common.model import CycleResult, EgoState, PerceivedObject
from common.scenario import Scenario
from common.usage import UsageError
from composition.closed_loop import ClosedLoopConfig, LocalPlanner, PathOutage, Restartable, SimOutcome, run_closed_loop
from nodekit.serving import PARENT_ENV


@dataclass(frozen=True)
class Job:
    """One closed-loop run: the scenario (already randomized if it is a trial), the planner and its seeds."""

    scenario: Scenario
    planner: str
    world_seed: int
    planner_seed: int
    tag: int = 0  # the run or trial index
    keep_trajectory: bool = False
    policy: str | None = None  # FCP's decision policy (None: the config's)
    outage: PathOutage | None = None  # the paths withheld for a while (`ClosedLoopConfig.path_outage`)
    keep_outcome: bool = False  # hand back the drive itself, its cycles included (`RunResult.outcome`)
    distributed: bool = False  # over the services, one process each (`fcp run --clock sim`), not in process

    @property
    def label(self) -> str:
        """The planner, with the policy when one is named: `fcp/risk`."""
        return self.planner if self.policy is None else f"{self.planner}/{self.policy}"


@dataclass(frozen=True)
class RunResult:
    job: Job
    report: RunReport
    runtime_mean_s: float  # mean wall time of one planning call [s]
    runtime_max_s: float  # [s]
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cycle_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the wall time of every planning call [ms]
    # its CPU time (the thread's): what the call costs without the waits of a busy machine's scheduler [ms]
    cycle_cpu_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    outcome: SimOutcome | None = None  # the whole drive, for a job that keeps it (`Job.keep_outcome`)
    band_rest: BandRest | None = None  # with an outage: where the car stood in it (`bench.rests`)


class _Timed:
    """A LocalPlanner that records the wall and CPU time of each planning call [s]."""

    def __init__(self, planner: LocalPlanner):
        self.planner = planner
        self.name = planner.name
        self.ref = planner.ref
        self.times: list[float] = []
        self.cpu_times: list[float] = []

    def step(self, objects: Sequence[PerceivedObject], ego: EgoState) -> CycleResult:
        t0, c0 = time.perf_counter(), time.thread_time()
        out = self.planner.step(objects, ego)
        self.cpu_times.append(time.thread_time() - c0)
        self.times.append(time.perf_counter() - t0)
        return out

    def restart_optimizer(self) -> None:
        if isinstance(self.planner, Restartable):
            self.planner.restart_optimizer()


def run_job(job: Job) -> RunResult:
    if job.distributed:
        return run_over_services(job)
    planner = _Timed(make_planner(job.planner, job.scenario, seed=job.planner_seed, policy=job.policy))
    outcome = run_closed_loop(job.scenario, planner, seed=job.world_seed,
                              config=ClosedLoopConfig(path_outage=job.outage),
                              keep_cycles=job.keep_outcome or job.outage is not None)
    times = np.asarray(planner.times) if planner.times else np.zeros(1)
    rest = None if job.outage is None else band_rest(job.scenario, job.world_seed, job.outage, outcome)
    return RunResult(job=job, report=outcome.report, runtime_mean_s=float(times.mean()),
                     runtime_max_s=float(times.max()),
                     trajectory=outcome.trajectory if job.keep_trajectory else np.zeros((0, 2)),
                     cycle_ms=1e3 * np.asarray(planner.times), cycle_cpu_ms=1e3 * np.asarray(planner.cpu_times),
                     outcome=outcome if job.keep_outcome else None,
                     band_rest=rest)


def cycle_times(results: Sequence[RunResult], cpu: bool = False) -> dict[str, float]:
    """p50/p99/max [ms] over every planning call of the runs, and the two ratios the cycle is held to
    (max/p50, p99/p50); wall time, or with `cpu` CPU time; NaN without calls."""
    ms = np.concatenate([r.cycle_cpu_ms if cpu else r.cycle_ms for r in results]) if results else np.zeros(0)
    if not ms.size:
        return {"p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "max_over_p50": math.nan,
                "p99_over_p50": math.nan}
    p50, p99, top = float(np.median(ms)), float(np.percentile(ms, 99)), float(ms.max())
    return {"p50_ms": p50, "p99_ms": p99, "max_ms": top, "max_over_p50": top / p50, "p99_over_p50": p99 / p50}


def run_over_services(job: Job) -> RunResult:
    """`job` driven over the services under the sim clock (`fcp run --clock sim`, a router and a process per
    stage of its own): the drive `run_job` computes in process, at the services' pace. Runtime: the perception →
    path latency."""
    if job.planner != "fcp" or job.outage is not None:
        raise UsageError("over the services only FCP runs (the baselines are no services), without an outage")
    with tempfile.TemporaryDirectory(prefix="fcp-bench-run-") as tmp:
        scenario, report = Path(tmp) / "scenario.json", Path(tmp) / "report.json"
        scenario.write_text(job.scenario.model_dump_json(exclude_none=True))
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
        cmd = [sys.executable, "-m", "cli.main", "run", "--scenario", str(scenario), "--seed", str(job.world_seed),
               "--report", str(report), "--endpoint", endpoint, "--clock", "sim", "--log-dir", str(Path(tmp) / "logs"),
               *(["--policy", job.policy] if job.policy else [])]
        # PARENT_ENV: the run ends with this process however it ends (nodekit.serving.die_with_parent)
        run = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT,
                             env={**os.environ, PARENT_ENV: str(os.getpid())})
        if not report.exists():
            tail = (run.stdout + run.stderr).strip().splitlines()[-3:]
            raise UsageError(f"{job.label} trial {job.tag}: fcp run exited {run.returncode}: {' | '.join(tail)}")
        body = json.loads(report.read_text())
    computed = RunReport.model_validate({k: v for k, v in body.items() if k in RunReport.model_fields})
    latency = computed.planner_stats
    return RunResult(job=job, report=computed, runtime_mean_s=latency.plan_ms_p50 / 1e3,
                     runtime_max_s=latency.plan_ms_max / 1e3)


class Progress:
    """A one-line progress bar on stderr (redrawn in place on a terminal, every 10 % otherwise)."""

    def __init__(self, total: int, label: str, enabled: bool = True, width: int = 30):
        self.total, self.label, self.enabled, self.width = max(total, 1), label, enabled, width
        self.done = 0
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self._last_decile = -1
        self._draw()

    def advance(self, note: str = "") -> None:
        self.done += 1
        self._draw(note)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr, flush=True)

    def _draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        frac = self.done / self.total
        decile = int(frac * 10)
        if not self.tty and decile == self._last_decile and self.done != self.total:
            return
        self._last_decile = decile
        elapsed = time.monotonic() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        bar = "#" * int(frac * self.width) + "." * (self.width - int(frac * self.width))
        line = (f"{self.label} [{bar}] {self.done}/{self.total}  {elapsed:5.0f} s"
                + (f", eta {eta:4.0f} s" if self.done < self.total and frac > 0 else "") + (f"  {note}" if note else ""))
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)


def run_jobs(jobs: Sequence[Job], processes: int | None = None, label: str = "runs",
             progress: bool = True) -> list[RunResult]:
    """Run every job, in parallel across `processes` (default: all cores), results in job order."""
    processes = max(1, min(processes or os.cpu_count() or 1, len(jobs)))
    bar = Progress(len(jobs), label, enabled=progress)
    results: list[RunResult | None] = [None] * len(jobs)
    try:
        if processes == 1:
            for k, job in enumerate(jobs):
                results[k] = run_job(job)
                bar.advance(f"{job.planner} #{job.tag}")
        else:
            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
            with ctx.Pool(processes) as pool:
                for k, res in pool.imap_unordered(_indexed, list(enumerate(jobs))):
                    results[k] = res
                    bar.advance(f"{res.job.planner} #{res.job.tag}")
    finally:
        bar.close()
    return [r for r in results if r is not None]


def _indexed(item: tuple[int, Job]) -> tuple[int, RunResult]:
    k, job = item
    return k, run_job(job)


def machine() -> dict[str, Any]:
    """Where and when the numbers were taken (the machine may be shared: load averages included)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "cpu": cpu, "cores": os.cpu_count(), "load_avg": [round(x, 2) for x in load],
        "python": platform.python_version(), "platform": platform.platform(),
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """The flags every bench of closed-loop runs has: --jobs, --json, --markdown, --quiet."""
    p.add_argument("--jobs", type=int, help="parallel processes (default: all cores)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    def cell(v: object) -> str:
        if isinstance(v, bool):
            return "Y" if v else "N"
        if isinstance(v, float):
            return "—" if not np.isfinite(v) else f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
