"""`fcp plan` end to end: each example scenario plans a valid path; bad input exits 2 with one line."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.json"))
STOPS_SHORT = {"stalled_centre"}  # its nominal gap (2.1 m for a 1.8 m car) is under the governor's gap_margin


def fcp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, check=False)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_plan_json_on_each_example(path, tmp_path):
    png = tmp_path / "plan.png"
    proc = fcp("plan", "--scenario", str(path), "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    n = len(out["corridor"]["s"])
    assert n == len(out["path"]["d"]) == len(out["corridor"]["d_lb"]) > 10
    d, lb, ub = (np.asarray(x) for x in (out["path"]["d"], out["corridor"]["d_lb"], out["corridor"]["d_ub"]))
    before = np.ones(n, dtype=bool)
    if path.stem in STOPS_SHORT:  # its gap is under the governor's margin: the car is blocked, the path stops
        assert out["status"] == "blocked" and out["partition"]["blocked"] and out["stop_s"] is not None
        before = np.asarray(out["corridor"]["s"]) < out["stop_s"]
    else:
        assert out["status"] in ("optimal", "slacked")
    slack = out["max_slack"] + 1e-6
    assert np.all((d >= lb - slack)[1:][before[1:]]) and np.all((d <= ub + slack)[1:][before[1:]])
    assert out["checks"]["inside_corridor"] and out["checks"]["footprint_clear"]
    assert np.max(np.abs(out["path"]["kappa"])) <= out["checks"]["kappa_limit"]
    assert set(out["timings_ms"]) == {"perception_proc", "decision", "bounds", "optimizer", "total"}
    assert set(out["partition"]) >= {"lower", "upper", "risk", "blocked"}
    assert png.stat().st_size > 10_000


def test_plan_paper_scenario_passes_the_parked_cars_on_the_left():
    out = json.loads(fcp("plan", "--scenario", str(ROOT / "scenarios" / "paper_comparative.json"), "--json").stdout)
    assert set(out["partition"]["lower"]) >= {"parked_1", "parked_2"}
    s, d = np.asarray(out["path"]["s"]), np.asarray(out["path"]["d"])
    beside = (s > 23) & (s < 35)
    assert np.all(d[beside] > 0.9)


@pytest.mark.parametrize("content, needle", [
    ("{", "invalid JSON"),
    ('{"format": "fcp-scenario/1"}', "name"),
])
def test_bad_scenario_exits_2_with_one_line(tmp_path, content, needle):
    f = tmp_path / "bad.json"
    f.write_text(content)
    proc = fcp("plan", "--scenario", str(f), "--json")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0] and needle in lines[0]
    assert proc.stdout == ""


def test_missing_scenario_file_exits_2():
    proc = fcp("plan", "--scenario", "/nonexistent/x.json")
    assert proc.returncode == 2 and "cannot read" in proc.stderr
