"""`fcp replay` on a log of a real distributed run: every stage replays to the recorded numbers;
a tampered recording is caught; `--publish` drives a live stage with the logged inputs."""

import json
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from cli.main import main as fcp
from common import topics
from common.codec import decode, encode
from common.messages import CorridorMsg
from common.transport import ServiceRuntime, ZenohSettings
from services.recorder.log import read_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "services"))
from node_helpers import TIMEOUT, Node

ROOT = Path(__file__).parents[2]
pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def run_log(recorded_run) -> Path:
    """The shared recorded `fcp run` of paper_comparative up to its first obstacle (tests/cli/conftest.py)."""
    return recorded_run.log


def _replay(capsys, *args: str) -> tuple[int, dict]:
    code = fcp(["replay", *args, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("stage", ["perception_proc", "decision", "bounds", "optimizer"])
def test_each_stage_replays_to_the_recorded_numbers(run_log, capsys, stage):
    code, out = _replay(capsys, str(run_log), "--stage", stage)
    assert code == 0, out
    assert out["passed"] and out["stage"] == stage and out["mismatching_cycles"] == []
    assert out["cycles"] >= 30 and out["skipped"] == 0
    assert all(v == 0.0 for v in out["max_abs"].values()), out["max_abs"]  # a lockstep log: exactly
    if stage == "optimizer":
        assert out["max_abs"]["d"] <= 1e-6 and "solve_ms" not in out["max_abs"]  # timings are not compared


def _tampered(src: Path, dst: Path, key: str, cycle: int) -> None:
    """A copy of `src` whose Corridor of `cycle` has d_ub raised by 1 cm."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g)
        w.start(profile="fcp")
        schemas, channels = {}, {}
        for schema, channel, m in make_reader(f).iter_messages():
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            data = m.data
            if channel.topic == key:
                msg = decode(data, CorridorMsg)
                if msg.header.cycle == cycle:
                    data = encode(msg.model_copy(update={"d_ub": np.asarray(msg.d_ub) + 0.01}))
            w.add_message(channels[channel.id], log_time=m.log_time, data=data, publish_time=m.publish_time,
                          sequence=m.sequence)
        w.finish()


def test_a_changed_recording_is_a_mismatch_at_its_cycle(run_log, capsys, tmp_path):
    key = topics.corridor("ego")
    cycle = [msg.header.cycle for _, msg in read_log(run_log).decoded(key)][10]
    bad = tmp_path / "bad.mcap"
    _tampered(run_log, bad, key, cycle)
    code, out = _replay(capsys, str(bad), "--stage", "bounds")
    assert code == 1 and not out["passed"]
    assert out["mismatching_cycles"] == [cycle]
    assert out["max_abs"]["d_ub"] == pytest.approx(0.01) and out["max_abs"]["d_lb"] == 0.0
    assert set(out["mismatches"][str(cycle)]) == {"d_ub"}


def test_replay_without_stage_or_with_a_bad_file_is_a_one_line_error(run_log, tmp_path, capsys):
    assert fcp(["replay", str(run_log)]) == 2
    (tmp_path / "x.mcap").write_bytes(b"nope")
    assert fcp(["replay", str(tmp_path / "x.mcap"), "--stage", "bounds"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("fcp: error:") for line in err)


def test_publish_drives_a_live_stage_with_the_logged_inputs(run_log, zenoh_endpoint, wait_for):
    """The log's messages but the corridors, onto a fresh namespace; a live bounds node recomputes them."""
    ns = f"t{uuid.uuid4().hex[:8]}"
    settings = ZenohSettings(mode="client", connect=(zenoh_endpoint,), namespace=ns)
    recorded = {msg.header.cycle: msg for _, msg in read_log(run_log).decoded(topics.corridor("ego"))}
    got: dict[int, CorridorMsg] = {}
    node = Node("bounds", settings)
    with ServiceRuntime("tester", settings) as rt:
        rt.subscribe_queue(topics.corridor(ns), CorridorMsg, lambda m: got.setdefault(m.header.cycle, m), maxlen=1000)
        try:
            node.wait_ready()
            proc = subprocess.run(
                [sys.executable, "-m", "cli.main", "replay", str(run_log), "--publish", "--stage", "bounds",
                 "--speed", "3", "--connect", zenoh_endpoint, "--namespace", ns],
                capture_output=True, text=True, cwd=ROOT, timeout=120, check=False)
            assert proc.returncode == 0, proc.stderr
            assert "without the bounds outputs" in proc.stdout
            wait_for(lambda: len(got) >= len(recorded) // 2, timeout=TIMEOUT, what="corridors from the live node")
        finally:
            node.stop()
    # the run was stopped at its goal: its last scenes may have no recorded corridor (bounds stopped first),
    # which the live node, given those scenes, computes; every other cycle it plans is one the run planned
    extra = set(got) - set(recorded)
    assert all(c > max(recorded) for c in extra), sorted(extra)
    got = {c: m for c, m in got.items() if c in recorded}
    for c, msg in got.items():  # the live stage plans what the recorded one did
        np.testing.assert_array_equal(msg.d_lb, recorded[c].d_lb)
        np.testing.assert_array_equal(msg.d_ub, recorded[c].d_ub)
