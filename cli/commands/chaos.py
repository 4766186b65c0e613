"""`fcp chaos --scenario F --report R.json`: a scripted fault schedule against a distributed run (DESIGN §4, §7)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from bench.rests import AT_REST, car_passing_at_rest
from cli.commands import UsageError, add_prediction_flag, scenario_arg
from cli.commands.run import DEFAULT_SCENARIO
from common import strict_json, topics
from common.scenario import Scenario
from common.transport import TransportError
from launch.run import RunRequest, service_specs
from launch.supervisor import PIPELINE, RECORDER, ServiceSpec, Supervisor
from services.recorder.config import RecorderConfig
from services.recorder.log import LogError, read_log
from tools.chaos import ChaosConfig, ChaosRun
from tools.chaos_figures import Loss, last_run, numbered_logs, recorder_loss, rest_spells, stream_messages
from tools.chaos_timelines import Observer

FLUSH_PERIOD = 0.1  # [s] the recorder's chunk flush period in a chaos run: a SIGKILL loses at most about this


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("chaos", help="a scripted fault schedule against a distributed run; writes a report")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario JSON file")
    p.add_argument("--report", required=True, metavar="JSON", help="write the chaos report here")
    p.add_argument("--record", type=Path, metavar="L.mcap",
                   help="the recording (a restarted recorder writes L.1.mcap beside it; default: a temporary file)")
    p.add_argument("--seed", type=int, help="perception-noise seed")
    p.add_argument("--policy", help="decision policy (cost, risk, hysteresis)")
    add_prediction_flag(p)
    p.add_argument("--endpoint", default="tcp/127.0.0.1:7447", help="where the supervisor's router listens")
    p.add_argument("--namespace", default="ego", help="vehicle namespace")
    p.add_argument("--log-dir", type=Path, help="service logs (default: a temporary folder)")
    p.add_argument("--config", type=Path, metavar="FILE", help="ChaosConfig JSON (schedule and limits)")
    p.set_defaults(run=run_chaos)


def _config(path: Path | None) -> ChaosConfig:
    if path is None:
        return ChaosConfig()
    try:
        return ChaosConfig.model_validate_json(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--config {path}: {str(err).splitlines()[0]}") from None


def _say(text: str) -> None:
    print(f"chaos: {text}", file=sys.stderr, flush=True)


def run_chaos(args: argparse.Namespace) -> int:
    scenario = scenario_arg(args.scenario)
    config = _config(args.config)
    work = Path(tempfile.mkdtemp(prefix="fcp-chaos-"))
    record = args.record or work / "chaos.mcap"
    record.parent.mkdir(parents=True, exist_ok=True)
    for old in numbered_logs(record):
        old.unlink()
    bridge_report = work / "bridge-report.json"
    recorder_cfg = work / "recorder.json"
    recorder_cfg.write_text(RecorderConfig(flush_period=FLUSH_PERIOD).model_dump_json(include={"flush_period"}))
    run = RunRequest(scenario=Path(args.scenario), clock="wall", time_scale=1.0, seed=args.seed,  # faults: real time
                     prediction=args.prediction, policy=args.policy, endpoint=args.endpoint, namespace=args.namespace)
    specs = [s for s in service_specs(run, bridge_report, None) if s.name != RECORDER]
    specs.insert(0, ServiceSpec(RECORDER, [str(record), "--numbered", "--config", str(recorder_cfg)], first=True))
    log_dir = args.log_dir or work / "logs"
    budget = scenario.time_limit + 180.0
    try:
        with Supervisor(specs, endpoint=args.endpoint, namespace=args.namespace, log_dir=log_dir) as sup:
            obs = Observer(sup.settings)  # a client of the run's router, of its run id: another run's not taken
            try:
                if not sup.wait_alive(timeout=60.0):
                    raise UsageError(f"services did not come up; see the logs in {log_dir}")
                chaos = ChaosRun(sup, obs, config, frame_period=1.0 / scenario.perception.rate_hz, progress=_say)
                if not chaos.warm_up():
                    raise UsageError(f"no local paths at full rate; see the logs in {log_dir}")
                v = args.namespace
                keys = [topics.channel(v, ch) for ch in topics.Channel] + [topics.diag(v, n) for n in PIPELINE]
                chaos.run(keys)
                _say("schedule done; waiting for the scenario's end")
                start = time.monotonic()
                while not bridge_report.exists():
                    if time.monotonic() - start > budget:
                        raise UsageError(f"no scenario end after {budget:.0f} s; see the logs in {log_dir}")
                    time.sleep(0.2)
                time.sleep(0.3)  # the bridge writes its report atomically, then the plot
                chaos.measure()
                if args.log_dir is not None:  # the raw timelines, for a closer look
                    strict_json.write(args.log_dir / "timelines.json", asdict(obs.snapshot()), indent=None)
                run_report = json.loads(bridge_report.read_text())
                restarts = sup.restarts()
                sup.terminate(PIPELINE)
                final = {n: d.published for n, d in obs.closing(PIPELINE, timeout=5.0).items()}
            finally:
                obs.close()
    except (TransportError, RuntimeError) as err:
        raise UsageError(str(err)) from None
    files = numbered_logs(record)
    try:
        logs = [read_log(f) for f in files]
    except LogError as err:
        raise UsageError(f"the recording is unreadable: {err}") from None
    loss = recorder_loss(stream_messages(m for log in logs for m in log.messages),
                         chaos.killed_windows(FLUSH_PERIOD), final)
    band = _band_rests(scenario, args.seed, chaos)
    report = _report(scenario.name, config, chaos, run_report, loss, files, restarts, final, band)
    strict_json.write(args.report, report)
    # the run went through: what is left in the work folder (the bridge's report, the recorder's config, and the
    # recording and logs unless --record / --log-dir put them elsewhere) is in the report or nobody's
    shutil.rmtree(work, ignore_errors=True)
    print(_summary(report))
    return 0 if report["passed"] else 1


def _band_rests(scenario: Scenario, seed: int | None, chaos: ChaosRun) -> list[dict[str, Any]]:
    """Each rest of the bridge's last run inside the band of a moving vehicle that then passed the car: when
    (world time [s]) and which vehicle."""
    out: list[dict[str, Any]] = []
    for spell in rest_spells(last_run(chaos.obs.snapshot().states), AT_REST):
        t, x, y, v = (np.array([getattr(s, k) for s in spell]) for k in ("stamp", "x", "y", "speed"))
        car = car_passing_at_rest(scenario, seed, t, x, y, v)
        if car is not None:
            out.append({"t": round(float(t[0]), 3), "car": car})
    return out


def _report(name: str, config: ChaosConfig, chaos: ChaosRun, run: dict[str, Any], loss: Loss, files: list[Path],
            restarts: dict[str, int], final: dict[str, int], band: list[dict[str, Any]]) -> dict[str, Any]:
    faults = [f.to_json() for f in chaos.faults]
    stops = [f.stop_latency_ms for f in chaos.faults if f.stop_latency_ms is not None]
    recoveries = [f.recovery_s for f in chaos.faults if f.recovery_s is not None]
    unstopped = [f"{f.kind} {f.target}" for f in chaos.faults if f.stale_event and f.stop_latency_ms is None]
    unrecovered = [f"{f.kind} {f.target}" for f in chaos.faults if f.recovery_s is None]
    max_stop = max(stops, default=0.0)
    max_rec = max(recoveries, default=0.0)
    problems = (
        (["collision"] if run["collision"] else []) + (["left the road"] if run["left_road"] else [])
        + [f"no stop after the stale path of {u}" for u in unstopped]
        + [f"no recovery after {u}" for u in unrecovered]
        + ([f"stop latency {max_stop:.0f} ms > {config.stop_limit_ms:.0f} ms"] if max_stop > config.stop_limit_ms
           else [])
        + ([f"recovery {max_rec:.2f} s > {config.recovery_limit_s:.2f} s"] if max_rec > config.recovery_limit_s
           else [])
        + ([f"the recorder lost {loss.lost} messages"] if loss.lost else [])
    )
    return {
        "scenario": name, "passed": not problems, "collision": run["collision"], "faults": faults,
        "max_stop_latency_ms": max_stop, "max_recovery_s": max_rec, "recorder_lost": loss.lost,
        "problems": problems,
        "limits": {"stop_latency_ms": config.stop_limit_ms, "recovery_s": config.recovery_limit_s},
        "stale_events": sum(f.stale_event for f in chaos.faults),
        # stops in a passing car's band (the tracker's minimal-risk stop leaves a band where it can)
        "band_rests": len(band), "band_rest_detail": band,
        "recorder": {"files": [str(f) for f in files], "excused": loss.excused, "lost_by_key": loss.by_key,
                     "final_published": final},
        "restarts": restarts,
        "run": {k: run.get(k) for k in ("passed", "left_road", "reached_goal", "completion_time")},
    }


def _summary(r: dict[str, Any]) -> str:
    head = (f"{r['scenario']} chaos: {'passed' if r['passed'] else 'FAILED'}  collision={r['collision']}  "
            f"stale-path events={r['stale_events']}  max stop latency={r['max_stop_latency_ms']:.0f} ms  "
            f"max recovery={r['max_recovery_s']:.2f} s  recorder lost={r['recorder_lost']}  "
            f"rests in a passing car's band={r['band_rests']}")
    lines = [head]
    for f in r["faults"]:
        stop = "-" if f["stop_latency_ms"] is None else f"{f['stop_latency_ms']:.0f} ms"
        rec = "-" if f["recovery_s"] is None else f"{f['recovery_s']:.2f} s"
        restart = "" if f["restart_s"] is None else f"  restart {f['restart_s']:.2f} s"
        lines.append(f"  t={f['t']:6.1f} s  {f['kind']:8s} {f['target']:16s} stop {stop:>7s}  recovery {rec:>7s}{restart}")
    lines += [f"  problem: {p}" for p in r["problems"]]
    return "\n".join(lines)
