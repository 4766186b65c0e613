"""`fcp bench optimizer|cycle|latency` on small sizes: the JSON fields exist and are sane (no timing asserts)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.harness import THREAD_VARS, percentiles, single_threaded
from bench.latency import _Tap, bench_scenario, breakdown, latency_stats, recorded_cycle, stage_stats
from common.codec import encode
from common.messages import DiagnosticsMsg, Header
from common.scenario import load_scenario
from common.transport import Observed
from services.optimizer.config import OptimizerConfig

ROOT = Path(__file__).resolve().parents[2]


def fcp(*argv: str, timeout: float = 120.0, env: dict[str, str] | None = None) -> dict:
    done = subprocess.run([sys.executable, "-m", "cli.main", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env, check=False)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_percentiles():
    p = percentiles(range(1, 101))
    assert p["p50_ms"] == 50.5 and p["max_ms"] == 100 and 98 < p["p99_ms"] <= 100 and p["mean_ms"] == 50.5
    assert np.isnan(percentiles([])["p50_ms"])


def test_optimizer_bench_json(tmp_path):
    png = tmp_path / "fig8.png"
    out = fcp("bench", "optimizer", "--n", "3", "--hard", "4", "--json", "--plot", str(png))
    assert out["n"] == 3 and out["horizon"] == 100 and out["threads"] == 1
    assert out["reference"] == "ipopt" and out["fast"] == "sqp"
    for block in (out, out["cold"]):
        for name in ("ipopt", "sqp"):
            s = block["solvers"][name]
            assert 0 < s["p50_ms"] <= s["p90_ms"] <= s["p99_ms"] <= s["max_ms"]
            assert s["failures"] == 0
        assert block["speedup_p50"] > 0
        assert 0 <= block["max_abs_dd"] <= 1e-3
        assert block["fast_failures_where_reference_ok"] == 0
    work = out["work"]  # the work budget against time, over the hard corpus's calls
    assert work["work_budget"] == OptimizerConfig().work_budget and work["calls"] == 5 * 4
    assert 0 < work["units_p50"] <= work["units_p99"] <= work["units_max"]
    # each run's first iteration is whole (at most 12 QP passes and 12 trial points past the budget)
    assert work["units_max"] <= work["work_budget"] + 24
    for clock in ("wall", "cpu"):
        assert 0 < work[clock]["ms_per_unit_p50"] <= work[clock]["ms_per_unit_p99"] <= work[clock]["ms_per_unit_max"]
        assert work[clock]["budget_ms_p50"] == pytest.approx(work["work_budget"] * work[clock]["ms_per_unit_p50"])
    on_car = out["hard"]["all"]["on_car"]  # the same corpus with the node's CPU clock as a deadline too
    assert sum(on_car["statuses"].values()) == 5 * 4
    assert 0 < on_car["cpu"]["p50_ms"] <= on_car["cpu"]["max_ms"]
    assert png.stat().st_size > 0


def test_optimizer_bench_rejects_unknown_solver():
    done = subprocess.run([sys.executable, "-m", "cli.main", "bench", "optimizer", "--n", "1", "--solvers", "nope"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT, check=False)
    assert done.returncode == 2 and "unknown solvers" in done.stderr


def test_cycle_bench_json():
    out = fcp("bench", "cycle", "--cycles", "5", "--json")
    assert 0 < out["p50_ms"] <= out["max_ms"]
    assert set(out["stages"]) == {"perception_proc", "decision", "bounds", "optimizer"}
    assert all(out["stages"][k]["p50_ms"] > 0 for k in ("perception_proc", "decision", "bounds", "optimizer"))
    assert out["vehicles"] == 20 and out["pedestrians"] == 30
    assert out["objects_perceived_min"] == 50 and out["solver"] == "sqp"


def test_latency_bench_json(tmp_path):
    out = fcp("bench", "latency", "--rate", "20", "--duration", "2", "--warmup", "0.5", "--json", timeout=150,
              env={**os.environ, "TMPDIR": str(tmp_path)})
    assert list(tmp_path.iterdir()) == []  # its scenario and logs went with it
    assert out["rate_hz"] == 20 and out["duration_s"] == 2
    assert 0 < out["cycles"] <= 60  # at most 20 Hz over 2 s (a loaded machine may run fewer)
    assert 0 <= out["dropped"] <= out["cycles"]
    assert 0 < out["p50_ms"] <= out["p99_ms"] <= out["max_ms"]
    assert 0 < out["inprocess_p50_ms"] <= out["inprocess_p99_ms"]  # the same frames through one Planner
    assert set(out["stages_p50_ms"]) == {"perception_proc", "decision", "bounds", "optimizer", "delivery"}
    assert all(v > 0 for v in out["stages_p50_ms"].values())
    assert 0 < out["hop_p50_ms"] and out["hop_floor_ms"] == 5 * out["hop_p50_ms"]  # a bare hop, echoed and halved
    # the stages as relays of a recorded cycle: every frame came through them
    assert out["chain_lost"] == 0 and 0 < out["chain_p50_ms"] <= out["chain_p99_ms"]
    parts = out["breakdown_p50_ms"]
    assert list(parts) == ["perception_proc", "decision", "bounds", "optimizer"]
    for stage in parts.values():
        assert list(stage) == ["hop", "wait", "decode", "core", "glue", "send"]
        assert stage["hop"] > 0 and stage["decode"] > 0 and stage["core"] > 0 and stage["send"] > 0
        assert min(stage.values()) >= 0


def test_latency_matching_by_cycle():
    ms = 1_000_000
    objects = [(c, 100 * ms * c, 100 * ms * c + ms // 10) for c in range(10)]  # (cycle, stamp, receive) [ns]
    paths = [(c, 0, 100 * ms * c + 4 * ms) for c in range(10) if c != 7]
    paths.append((3, 0, 100 * ms * 3 + 9 * ms))  # a second path of cycle 3 does not count
    stats = latency_stats(objects, paths, 100 * ms, 900 * ms)  # cycles 1..8
    assert stats["cycles"] == 8 and stats["dropped"] == 1
    assert stats["p50_ms"] == stats["max_ms"] == 4.0
    assert stats["receive_to_path_p50_ms"] == 3.9


def test_stage_shares_are_the_differences_of_the_publish_stamps():
    ms = 1_000_000
    objects = [(c, 100 * ms * c, 0) for c in range(6)]  # (cycle, stamp, receive) [ns]
    def after(d_ms: float, skip: int | None = None):
        return [(c, 100 * ms * c + int(d_ms * ms), 0) for c in range(6) if c != skip]
    outputs = {"perception_proc": after(2), "decision": after(3, skip=4), "bounds": after(3.5),
               "optimizer": [(c, 100 * ms * c + 8 * ms, 100 * ms * c + 9 * ms) for c in range(6)]}
    outputs["optimizer"].append((2, 0, 0))  # a second path of cycle 2 does not count
    stats = stage_stats(objects, outputs, 100 * ms, 600 * ms)  # cycles 1..5, 4 lacks its partition
    assert stats == {"perception_proc": 2.0, "decision": 1.0, "bounds": 0.5, "optimizer": 4.5, "delivery": 1.0}


def test_bench_scenario_keeps_the_ego_short_of_the_goal():
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    out = bench_scenario(sc, 50.0, 90.0)
    assert out.perception.rate_hz == 50.0 and out.time_limit >= 90.0
    assert out.ego.cruise_speed * 90.0 < sc.goal.s - sc.ego.start.s


def test_thread_limit_is_read_from_the_environment(monkeypatch):
    for v in THREAD_VARS:
        monkeypatch.setenv(v, "1")
    assert single_threaded()
    monkeypatch.setenv(THREAD_VARS[0], "4")
    assert not single_threaded()


def _diag(service: str, latency: dict[str, float]) -> DiagnosticsMsg:
    return DiagnosticsMsg(header=Header.for_cycle(0), service=service, instance="i", pid=1, state="running",
                          published=0, received=0, rejected=0, dropped=0, errors=0, rejected_by_key={},
                          dropped_by_key={}, rates_hz={}, latency_ms=latency, notes=[])


def test_a_stage_breakdown_takes_its_input_core_and_output_windows_apart():
    lat = {"frenet/obstacles.hop.p50": 0.4, "frenet/obstacles.wait.p50": 0.05, "frenet/obstacles.decode.p50": 0.15,
           "frenet/obstacles.handle.p50": 0.8, "core.p50": 0.5, "decision/partition.send.p50": 0.1,
           "vehicle/state.hop.p50": 9.0}
    parts = breakdown(_diag("decision", lat))
    assert parts == pytest.approx({"hop": 0.4, "wait": 0.05, "decode": 0.15, "core": 0.5, "glue": 0.2, "send": 0.1})
    assert breakdown(_diag("tracker", lat)) is None  # not on the chain
    del lat["decision/partition.send.p50"]
    assert breakdown(_diag("decision", lat)) is None  # a window not there yet


def _seen(cycle: int, source: str) -> Observed:
    """A message of `cycle` as the tap keeps it (recorded_cycle reads its header and payload only)."""
    msg = _diag(source, {}).model_copy(update={"header": Header.for_cycle(cycle)})
    return Observed("k", msg, 0, encode(msg))


def test_the_chain_floor_relays_the_middle_cycle_every_stage_carried():
    tap = _Tap()
    tap.objects = [_seen(c, "bridge") for c in range(1, 6)]
    for name in ("perception_proc", "decision", "bounds"):
        tap.stages[name] = [_seen(c, name) for c in range(2, 6)]
    tap.paths = [_seen(c, "optimizer") for c in (2, 3, 4)]  # cycle 5 lost its path
    frame, outputs = recorded_cycle(tap)
    assert frame == _seen(3, "bridge").payload  # cycles 2, 3 and 4 went all the way: the middle one
    assert list(outputs) == ["perception_proc", "decision", "bounds", "optimizer"]
    assert outputs["bounds"] == _seen(3, "bounds").payload
    tap.paths = []
    with pytest.raises(RuntimeError, match="no cycle"):
        recorded_cycle(tap)
