"""Bad input never crashes a command (hypothesis): mutated scenarios through `fcp plan --json` and a short
`fcp sim`, truncated and corrupted MCAP logs through `fcp inspect` / `fcp replay`, mutated `--config` JSON
of every service.

Every run exits 0, 1 (the run failed its scenario) or 2 (bad input), within a generous time bound, without a
traceback, and a 2 comes with exactly one line on stderr; a damaged log is reported, by that exit 2 or by an
`fcp: warning: FILE: ...` line. Most runs are in process (`cli.main.main`, stdout
and stderr captured) to keep CI cheap; a handful go through real subprocesses to prove the exit codes and
the absence of a traceback end to end. `FCP_SLOW=1` runs 2,000 scenario examples instead of the CI default.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli.main import main
from common import topics
from common.codec import encode
from common.messages import Header, LocalPathMsg, ObjectListMsg, ReferencePathMsg, VehicleStateMsg
from common.scenario import load_scenario
from composition.pipeline import Planner, PlannerConfig
from nodekit.flags import load_overrides, with_overrides
from services.recorder.core import RecorderCore
from services.recorder.log import LogWriter
from services.tracker.config import TrackerConfig
from simulation.world import World

ROOT = Path(__file__).parents[2]
SCENARIOS = {p.stem: json.loads(p.read_text()) for p in sorted((ROOT / "scenarios").glob("*.json"))}
SLOW = os.environ.get("FCP_SLOW") == "1"
PLAN_EXAMPLES = 2000 if SLOW else 100
SIM_EXAMPLES = 200 if SLOW else 8
LOG_EXAMPLES = 300 if SLOW else 30
CONFIG_EXAMPLES = 400 if SLOW else 40
TIME_BOUND = 120.0  # [s] per run: a hang, not a slow machine (2 shared cores)
# the big numbers run for many minutes in one test: pytest-timeout's 300 s would end them, not a hang
pytestmark = pytest.mark.timeout(3 * 3600 if SLOW else 300)
SIM_TIME = 0.3  # [s] simulated: a short sim is a few planning cycles


@dataclass(frozen=True)
class Run:
    code: int
    out: str
    err: str
    seconds: float


def run_cli(argv: list[str]) -> Run:
    """`fcp ARGV` in this process; an exception escaping `main` fails the test with its traceback."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 1
        except Exception:  # noqa: BLE001 — what this test exists to catch
            pytest.fail(f"fcp {' '.join(argv)} raised:\n{traceback.format_exc()}")
    return Run(int(code or 0), out.getvalue(), err.getvalue(), time.monotonic() - t0)


def strict_loads(text: str) -> object:
    """JSON as a strict parser (jq, JSON.parse) reads it: NaN and ±Infinity are errors, not numbers."""
    def refuse(literal: str) -> None:
        raise ValueError(f"not JSON: {literal}")
    return json.loads(text, parse_constant=refuse)


def check(run: Run, what: str) -> None:
    """The contract of every command on any input."""
    assert run.seconds < TIME_BOUND, f"{what}: took {run.seconds:.0f} s"
    assert "Traceback" not in run.err, f"{what}: {run.err}"
    assert run.code in (0, 1, 2), f"{what}: exit {run.code}: {run.err}"
    if run.code == 2:
        lines = [ln for ln in run.err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("fcp"), f"{what}: exit 2 with {run.err!r}"


# -- scenario mutations ------------------------------------------------------------------------
EXTREMES = [0, -1, 1, 0.5, 1e-9, -1e-9, 1e308, -1e308, 1e6, -1e6, 2**63, 3.15, float("nan"), float("inf"),
            -float("inf"), "", "x", None, True, [], {}, [0, 0], [[0, 0]]]
FACTORS = [-1.0, 0.0, 1e-6, 1e-3, 0.1, 0.9, 1.1, 10.0, 1e3, 1e9]


def _paths(doc, prefix=()):
    """Every (path, value) in a JSON document, lists by index (at most the first 4 items)."""
    if isinstance(doc, dict):
        items = doc.items()
    elif isinstance(doc, list):
        items = list(enumerate(doc))[:4]
    else:
        return
    for k, v in items:
        yield prefix + (k,), v
        yield from _paths(v, prefix + (k,))


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


@st.composite
def mutation(draw, doc: dict) -> dict:
    """`doc` changed at one place: an extreme, a scaled number, a removed key, an emptied, cut or
    duplicated list, an unknown key."""
    doc = copy.deepcopy(doc)
    path, value = draw(st.sampled_from(list(_paths(doc))))
    parent = _get(doc, path[:-1])
    key = path[-1]
    kinds = ["extreme", "delete", "unknown"]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        kinds += ["scale", "scale", "shift"]
    if isinstance(value, list) and value:
        kinds += ["empty", "duplicate", "duplicate", "single", "reverse"]
    how = draw(st.sampled_from(kinds))
    if how == "extreme":
        parent[key] = copy.deepcopy(draw(st.sampled_from(EXTREMES)))
    elif how == "delete":
        if isinstance(parent, dict):
            del parent[key]
        else:
            parent.pop(key)
    elif how == "unknown":
        target = value if isinstance(value, dict) else parent if isinstance(parent, dict) else doc
        target["unknown_field"] = 1
    elif how == "scale":
        parent[key] = value * draw(st.sampled_from(FACTORS))
    elif how == "shift":
        parent[key] = value + draw(st.sampled_from([-100.0, -10.0, -1.0, -0.1, 0.1, 1.0, 10.0, 100.0]))
    elif how == "empty":
        parent[key] = []
    elif how == "duplicate":
        i = draw(st.integers(0, len(value) - 1))
        parent[key] = value[: i + 1] + [copy.deepcopy(value[i])] + value[i + 1:]
    elif how == "single":
        parent[key] = value[:1]
    else:
        parent[key] = value[::-1]
    return doc


@st.composite
def scenario_docs(draw) -> dict:
    doc = SCENARIOS[draw(st.sampled_from(sorted(SCENARIOS)))]
    for _ in range(draw(st.integers(1, 3))):
        doc = draw(mutation(doc))
    return doc


def _write(tmp: Path, doc: object) -> Path:
    f = tmp / "scenario.json"
    f.write_text(json.dumps(doc))  # NaN and Infinity as their JS literals, as a careless writer would
    return f


FUZZ = settings(deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))


@settings(FUZZ, max_examples=PLAN_EXAMPLES)
@given(doc=scenario_docs())
def test_fuzz_plan_json_never_crashes(doc, tmp_path_factory):
    f = _write(tmp_path_factory.mktemp("plan"), doc)
    run = run_cli(["plan", "--scenario", str(f), "--json"])
    check(run, f"plan {json.dumps(doc)[:2000]}")
    if run.code == 0:
        out = strict_loads(run.out)  # strict JSON: a fallback's cost is null, never NaN
        assert out["status"] in ("optimal", "slacked", "fallback", "blocked")
        assert (out["cost"] is None) or out["status"] != "fallback" or np.isfinite(out["cost"])


@settings(FUZZ, max_examples=SIM_EXAMPLES)
@given(doc=scenario_docs())
def test_fuzz_short_sim_never_crashes(doc, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sim")
    if isinstance(doc, dict) and isinstance(doc.get("time_limit"), (int, float)) and doc["time_limit"] > SIM_TIME:
        doc = {**doc, "time_limit": SIM_TIME}  # short: bad values, not long runs, are under test
    elif isinstance(doc, dict) and "time_limit" not in doc:
        doc = {**doc, "time_limit": SIM_TIME}
    f = _write(tmp, doc)
    run = run_cli(["sim", "--scenario", str(f), "--report", str(tmp / "r.json"), "--quiet"])
    check(run, f"sim {json.dumps(doc)[:2000]}")
    if run.code in (0, 1):
        strict_loads((tmp / "r.json").read_text())  # a report is strict JSON: a missing figure is null, never NaN


# -- the three inputs and the ends of the process, in real subprocesses ----------------------------
def _doc(name: str, change) -> dict:
    doc = copy.deepcopy(SCENARIOS[name])
    change(doc)
    return doc


END_TO_END = {
    "coincident_waypoints": _doc("paper_comparative",
                                 lambda d: d["reference_path"].update(waypoints=[[1.0, 1.0]] * 3)),
    "obstacle_1e308_long": _doc("paper_comparative", lambda d: d["obstacles"][0].update(length=1e308)),
    "ego_50m_off_road": _doc("paper_comparative", lambda d: d["ego"]["start"].update(d=50.0)),
}


@pytest.mark.parametrize("name", sorted(END_TO_END))
def test_bad_scenarios_exit_2_with_one_line_in_a_real_process(name, tmp_path):
    f = _write(tmp_path, END_TO_END[name])
    proc = subprocess.run([sys.executable, "-m", "cli.main", "plan", "--scenario", str(f)], capture_output=True,
                          text=True, cwd=ROOT, timeout=TIME_BOUND, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"fcp: error: {f}: "), proc.stderr


def test_unusual_values_warn_one_line_and_plan(tmp_path):
    """The ego on the road's edge: legal, planned (exit 0), one warning line naming the field."""
    doc = _doc("paper_comparative", lambda d: d["ego"]["start"].update(d=-2.2))
    f = _write(tmp_path, doc)
    run = run_cli(["plan", "--scenario", str(f), "--json"])
    check(run, "plan on the road's edge")
    assert run.code == 0, run.err
    warnings = [ln for ln in run.err.splitlines() if ln.startswith("fcp: warning:")]
    assert len(warnings) == 1 and "ego.start.d" in warnings[0], run.err
    assert json.loads(run.out)["status"] in ("optimal", "slacked", "fallback", "blocked")


# -- MCAP logs ---------------------------------------------------------------------------------
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory) -> bytes:
    """A small real log (the recorder's core and writer): route, objects, ego state and paths of 4 cycles."""
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    world = World(sc)
    objs, ego = world.perceive(np.random.default_rng(0), noise=False), world.ego_state()
    result = Planner.for_scenario(sc).step(objs, ego).result

    def h(cycle: int, stamp: int, source: str) -> Header:
        return Header(stamp_ns=stamp, seq=cycle, source=source, cycle=cycle)

    items = [(topics.reference(), encode(ReferencePathMsg.from_scenario(sc, h(0, T0, "vehicle_bridge"))), T0)]
    for c in range(4):
        stamp = T0 + (c * 100 + 1) * MS
        items.append((topics.objects(), encode(ObjectListMsg.from_perception(objs, ego, h(c, stamp, "vb"))),
                      stamp + MS))
        items.append((topics.vehicle_state(), encode(VehicleStateMsg.from_ego(ego, sc.ego.vehicle,
                                                                              h(c, stamp, "vb"))), stamp + MS))
        items.append((topics.local_path(), encode(LocalPathMsg.from_result(result, h(c, stamp + 4 * MS,
                                                                                       "optimizer"), None, "g", 1)),
                      stamp + 5 * MS))
    core = RecorderCore()
    buf = io.BytesIO()
    w = LogWriter(buf, chunk_size=2048)  # several chunks: a cut keeps the whole ones
    for key, payload, log_time in sorted(items, key=lambda i: i[2]):
        for e in core.ingest(key, payload, log_time):
            w.write(e)
    w.finish()
    return buf.getvalue()


@st.composite
def damaged(draw, data: bytes) -> bytes:
    """The log cut short, bytes flipped or overwritten, a range removed or repeated, or garbage."""
    how = draw(st.sampled_from(["truncate", "flip", "overwrite", "remove", "repeat", "garbage", "empty"]))
    n = len(data)
    if how == "truncate":
        return data[: draw(st.integers(0, n - 1))]
    if how == "flip":
        out = bytearray(data)
        for i in draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=8)):
            out[i] ^= draw(st.integers(1, 255))
        return bytes(out)
    if how == "overwrite":
        i = draw(st.integers(0, n - 1))
        return data[:i] + draw(st.binary(min_size=1, max_size=64)) + data[i + 64:]
    if how in ("remove", "repeat"):
        i = draw(st.integers(0, n - 1))
        j = draw(st.integers(i, min(n, i + 2048)))
        return data[:i] + (data[i:j] * 2 if how == "repeat" else b"") + data[j:]
    if how == "garbage":
        return data[:8] + draw(st.binary(max_size=512))
    return b""


@pytest.mark.parametrize("verb", ["inspect", "replay"])
def test_fuzz_damaged_logs_never_crash(verb, log_bytes, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(verb)
    stages = ["perception_proc", "decision", "bounds", "optimizer"]
    intact = run_cli(["inspect", "--json", str(_log(tmp, log_bytes))])
    assert intact.code == 0 and json.loads(intact.out), intact.err  # the fixture is a real, readable log

    @settings(FUZZ, max_examples=LOG_EXAMPLES)
    @given(data=damaged(log_bytes), stage=st.sampled_from(stages), as_json=st.booleans())
    def fuzz(data: bytes, stage: str, as_json: bool) -> None:
        f = _log(tmp, data)
        argv = ["inspect", str(f)] if verb == "inspect" else ["replay", str(f), "--stage", stage]
        run = run_cli(argv + (["--json"] if as_json else []))
        check(run, f"{verb} of {len(data)} bytes")
        if data != log_bytes:  # the damage is reported: an error (exit 2), or a warning naming the file
            warned = any(ln.startswith(f"fcp: warning: {f}: ") for ln in run.err.splitlines())
            assert run.code == 2 or warned, f"{verb} of a damaged log ({len(data)} bytes) said nothing: {run.err!r}"

    fuzz()


def _log(tmp: Path, data: bytes) -> Path:
    f = tmp / "L.mcap"
    f.write_bytes(data)
    return f


# -- service --config --------------------------------------------------------------------------
VEHICLE = load_scenario(ROOT / "scenarios" / "paper_comparative.json").ego.vehicle
CONFIGS = {name: getattr(PlannerConfig.for_vehicle(VEHICLE), name)
           for name in ("perception", "decision", "bounds", "optimizer")} | {
    "tracker": TrackerConfig.for_vehicle(VEHICLE)}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_fuzz_service_config_is_one_line_error_or_a_valid_config(name, tmp_path_factory):
    """`load_overrides` is what `fcp service NAME --config F` runs before it opens a session."""
    base = CONFIGS[name]
    model = type(base)
    doc = json.loads(base.model_dump_json())
    tmp = tmp_path_factory.mktemp(name)

    @settings(FUZZ, max_examples=CONFIG_EXAMPLES)
    @given(doc=st.one_of(mutation(doc), st.just(doc).flatmap(mutation).flatmap(mutation)))
    def fuzz(doc: dict) -> None:
        f = tmp / "config.json"
        f.write_text(json.dumps(doc))
        try:
            overrides = load_overrides(f, model)
        except ValueError as err:
            assert "\n" not in str(err).splitlines()[0] and str(err).startswith(f"--config {f}: ")
            return
        config = with_overrides(base, overrides)
        assert all(np.all(np.isfinite(v)) for v in config.model_dump().values()
                   if isinstance(v, float)), config

    fuzz()


BAD_CONFIGS = {
    "bounds": '{"no_such_field": -1}',
    "optimizer": '{"solver": "ipopt"',
    "tracker": "\xff\xfe not text",
    "decision": "[1, 2]",
    "perception_proc": '{"ds": NaN}',
}


@pytest.mark.parametrize("name", sorted(BAD_CONFIGS))
def test_bad_service_config_exits_2_with_one_line_before_connecting(name, tmp_path):
    f = tmp_path / "config.json"
    f.write_bytes(BAD_CONFIGS[name].encode("latin-1"))
    run = run_cli(["service", name, "--config", str(f), "--connect", "tcp/127.0.0.1:9"])
    check(run, f"service {name}")
    assert run.code == 2 and str(f) in run.err, run.err


def test_bad_service_config_in_a_real_process(tmp_path):
    f = tmp_path / "config.json"
    f.write_text('{"ds": -1}')
    proc = subprocess.run([sys.executable, "-m", "cli.main", "service", "bounds", "--config", str(f),
                           "--connect", "tcp/127.0.0.1:9"], capture_output=True, text=True, cwd=ROOT,
                          timeout=TIME_BOUND, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0], proc.stderr
