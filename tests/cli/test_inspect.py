"""`fcp inspect`: counts, rates, span, cycles and the perception → path latency of a log whose
timing is known (written with the recorder's core and mcap writer, in process)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common import topics
from common.codec import encode
from common.messages import Header, LocalPathMsg, ObjectListMsg, ReferencePathMsg, VehicleStateMsg
from common.scenario import load_scenario
from composition.pipeline import Planner
from services.recorder.core import RecorderCore
from services.recorder.log import LogWriter, read_log
from services.recorder.summary import summarize
from simulation.world import World

ROOT = Path(__file__).parents[2]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
CYCLES = 10  # frames 0..9 every 100 ms; cycle c's path arrives 5 + c ms after its frame, cycle 9 has none


def _write(path: Path, items: list[tuple[str, bytes, int]]) -> None:
    core = RecorderCore()
    with open(path, "wb") as f:
        w = LogWriter(f, chunk_size=8192)  # several chunks: a cut file keeps the whole ones
        for key, payload, log_time in sorted(items, key=lambda i: i[2]):
            for e in core.ingest(key, payload, log_time):
                w.write(e)
        w.finish()


def _h(cycle: int, stamp: int, seq: int, source: str) -> Header:
    return Header(stamp_ns=stamp, seq=seq, source=source, cycle=cycle)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory) -> Path:
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    world = World(sc)
    objs, ego = world.perceive(np.random.default_rng(0), noise=False), world.ego_state()
    result = Planner.for_scenario(sc).step(objs, ego).result
    items = [(topics.reference(), encode(ReferencePathMsg.from_scenario(sc, _h(0, T0, 0, "vehicle_bridge"))), T0)]
    for c in range(CYCLES):
        stamp = T0 + (c * 100 + 1) * MS
        items.append((topics.objects(), encode(ObjectListMsg.from_perception(objs, ego, _h(c, stamp, c, "vb"))),
                      stamp + MS))
        items.append((topics.vehicle_state(), encode(VehicleStateMsg.from_ego(ego, sc.ego.vehicle,
                                                                              _h(c, stamp, c, "vb"))), stamp + MS))
        if c < CYCLES - 1:
            path = LocalPathMsg.from_result(result, _h(c, stamp + (4 + c) * MS, c, "optimizer"), None, "g", 1)
            items.append((topics.local_path(), encode(path), stamp + (5 + c) * MS))
    out = tmp_path_factory.mktemp("inspect") / "L.mcap"
    _write(out, items)
    return out


def _inspect(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", "inspect", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=False)


def test_inspect_json_counts_rates_cycles_and_latency(log_file, tmp_path):
    png = tmp_path / "P.png"
    proc = _inspect(str(log_file), "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["complete"] and s["namespace"] == "ego"
    ch = s["channels"]
    assert ch[topics.objects()]["count"] == CYCLES and ch[topics.local_path()]["count"] == CYCLES - 1
    assert ch[topics.objects()]["rate_hz"] == pytest.approx(10.0)
    assert ch[topics.objects()]["schema"] == "fcp.ObjectListMsg" and ch[topics.objects()]["encoding"] == "msgpack"
    assert ch["scene/ego/path"]["schema"] == "foxglove.SceneUpdate"
    assert s["duration_s"] == pytest.approx(((CYCLES - 1) * 100 + 2) / 1e3)  # first route → last frame's receipt
    assert s["cycles"] == {"frames": CYCLES, "paths": CYCLES - 1, "with_path": CYCLES - 1, "without_path": 1,
                           "first": 0, "last": CYCLES - 1}
    lat = s["latency_ms"]
    want = np.arange(CYCLES - 1) + 5.0  # path receipt − frame stamp
    assert lat["count"] == CYCLES - 1
    assert lat["p50"] == pytest.approx(np.median(want)) and lat["max"] == pytest.approx(want.max())
    assert lat["min"] == pytest.approx(5.0)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_inspect_text_names_every_channel(log_file):
    proc = _inspect(str(log_file))
    assert proc.returncode == 0, proc.stderr
    for key in (topics.objects(), topics.local_path(), topics.reference(), "scene/ego/route"):
        assert key in proc.stdout
    assert "perception frame → local path: p50 9.00 ms" in proc.stdout


def test_inspect_a_truncated_log_recovers_what_was_flushed(log_file, tmp_path):
    data = log_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = read_log(cut)
    assert not log.complete
    s = summarize(log)
    assert 0 < s.messages < summarize(read_log(log_file)).messages
    proc = _inspect(str(cut), "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["complete"] is False
    assert proc.stderr.startswith(f"fcp: warning: {cut}: incomplete log: "), proc.stderr
    assert json.loads(proc.stdout)["warnings"] == [proc.stderr.removeprefix(f"fcp: warning: {cut}: ").strip()]


def test_inspect_and_replay_name_a_byte_changed_outside_the_chunks(log_file, tmp_path):
    data = bytearray(log_file.read_bytes())
    at = data.index(b"fcp-recorder")  # the header record's library name: outside every chunk
    data[at] ^= 0x20
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    proc = _inspect(str(bad), "--json")
    assert proc.returncode == 0, proc.stderr  # everything is still read: the chunks' CRCs hold
    assert proc.stderr.startswith(f"fcp: warning: {bad}: damaged log: the data section's CRC fails"), proc.stderr
    assert json.loads(proc.stdout)["messages"] == summarize(read_log(log_file)).messages
    replay = subprocess.run([sys.executable, "-m", "cli.main", "replay", str(bad), "--stage", "optimizer", "--json"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert f"fcp: warning: {bad}: damaged log: the data section's CRC fails" in replay.stderr, replay.stderr


def test_inspect_rejects_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    proc = _inspect(str(bad))
    assert proc.returncode == 2 and proc.stderr.startswith("fcp: error:") and len(proc.stderr.splitlines()) == 1
    assert _inspect(str(tmp_path / "missing.mcap")).returncode == 2
