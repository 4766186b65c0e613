"""`fcp bench optimizer|cycle|latency` on small sizes: the JSON fields exist and are sane (no timing asserts)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench.harness import THREAD_VARS, percentiles, single_threaded
from bench.latency import bench_scenario, latency_stats, stage_stats
from common.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def fcp(*argv: str, timeout: float = 120.0) -> dict:
    done = subprocess.run([sys.executable, "-m", "cli.main", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_percentiles():
    p = percentiles(range(1, 101))
    assert p["p50_ms"] == 50.5 and p["max_ms"] == 100 and 98 < p["p99_ms"] <= 100 and p["mean_ms"] == 50.5
    assert np.isnan(percentiles([])["p50_ms"])


def test_optimizer_bench_json(tmp_path):
    png = tmp_path / "fig8.png"
    out = fcp("bench", "optimizer", "--n", "3", "--json", "--plot", str(png))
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
    assert png.stat().st_size > 0


def test_optimizer_bench_rejects_unknown_solver():
    done = subprocess.run([sys.executable, "-m", "cli.main", "bench", "optimizer", "--n", "1", "--solvers", "nope"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and "unknown solvers" in done.stderr


def test_cycle_bench_json():
    out = fcp("bench", "cycle", "--cycles", "5", "--json")
    assert 0 < out["p50_ms"] <= out["max_ms"]
    assert set(out["stages"]) == {"dp", "dg", "bg", "po"}
    assert all(out["stages"][k]["p50_ms"] > 0 for k in ("dp", "dg", "bg", "po"))
    assert out["vehicles"] == 20 and out["pedestrians"] == 30
    assert out["objects_perceived_min"] == 50 and out["solver"] == "sqp"


def test_latency_bench_json():
    out = fcp("bench", "latency", "--rate", "20", "--duration", "2", "--warmup", "0.5", "--json", timeout=150)
    assert out["rate_hz"] == 20 and out["duration_s"] == 2
    assert 0 < out["cycles"] <= 60  # at most 20 Hz over 2 s (a loaded machine may run fewer)
    assert 0 <= out["dropped"] <= out["cycles"]
    assert 0 < out["p50_ms"] <= out["p99_ms"] <= out["max_ms"]
    assert 0 < out["inprocess_p50_ms"] <= out["inprocess_p99_ms"]  # the same frames through one Planner
    assert set(out["stages_p50_ms"]) == {"perception_proc", "decision", "bounds", "optimizer", "delivery"}
    assert all(v > 0 for v in out["stages_p50_ms"].values())
    assert 0 < out["hop_p50_ms"] and out["hop_floor_ms"] == 5 * out["hop_p50_ms"]  # a bare hop, echoed and halved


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
