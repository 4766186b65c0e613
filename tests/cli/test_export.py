"""`fcp export L.mcap --foxglove F.mcap`: every channel of F decodes as Foxglove decodes it, the
numbers survive, the file's metadata records and the channels' metadata are carried over."""

import base64
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cli.main import main as fcp
from common import topics
from common.codec import encode
from common.messages import (
    CommandMsg,
    CorridorMsg,
    DiagnosticsMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.scenario import load_scenario
from composition.pipeline import Planner
from services.recorder.core import REJECTED_PREFIX, RecorderCore
from services.recorder.export import model_schema
from services.recorder.log import LogWriter
from simulation.world import World

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "services" / "recorder"))
from foxglove_rules import decode_log, json_schema_problems

ROOT = Path(__file__).parents[2]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def _h(cycle: int, ms: int, source: str) -> Header:
    return Header(stamp_ns=T0 + ms * MS, seq=cycle, source=source, cycle=cycle)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory) -> tuple[Path, dict[str, object]]:
    """Two planning cycles of every message type, a diagnostics message (dicts), an unknown key, a
    rejected payload and a metadata record, written by the recorder's core."""
    sc = load_scenario(ROOT / "scenarios" / "paper_comparative.json")
    world = World(sc)
    objs, ego = world.perceive(np.random.default_rng(0), noise=False), world.ego_state()
    res = Planner.for_scenario(sc).step(objs, ego)
    items: list[tuple[str, bytes]] = [(topics.reference(), encode(ReferencePathMsg.from_scenario(sc, _h(0, 0, "vb"))))]
    last: dict[str, object] = {}
    for c in range(2):
        msgs = {
            topics.vehicle_state(): VehicleStateMsg.from_ego(ego, sc.ego.vehicle, _h(c, 10 * c, "vb")),
            topics.objects(): ObjectListMsg.from_perception(objs, ego, _h(c, 10 * c, "vb")),
            topics.frenet_obstacles(): FrenetObstaclesMsg.from_scene(res.scene, _h(c, 10 * c + 1, "pp"), ego),
            topics.partition(): PartitionMsg.from_partition(res.partition, _h(c, 10 * c + 2, "dg"), "g", 1),
            topics.corridor(): CorridorMsg.from_corridor(res.corridor, _h(c, 10 * c + 3, "bg"), "g", 1),
            topics.local_path(): LocalPathMsg.from_result(res.result, _h(c, 10 * c + 8, "po"), None, "g", 1),
            topics.command(): CommandMsg(header=_h(c, 10 * c + 9, "tr"), speed=1.0, accel=0.1, steer=0.01,
                                         stop=False, reason="", path_cycle=None if c == 0 else c - 1),
        }
        items += [(k, encode(m)) for k, m in msgs.items()]
        last = msgs
    diag = DiagnosticsMsg(header=_h(1, 30, "optimizer"), service="optimizer", instance="i", pid=1, state="running",
                          published=3, received=4, rejected=0, dropped=0, errors=0, rejected_by_key={},
                          dropped_by_key={topics.corridor(): 2}, rates_hz={topics.corridor(): 50.0},
                          latency_ms={"solve_p50": 12.5}, notes=["n"])
    items += [(topics.diag("ego", "optimizer"), encode(diag)), ("fcp/ego/something/else", b"\x01\x02"),
              (topics.corridor(), b"\x00garbage")]
    path = tmp_path_factory.mktemp("export") / "L.mcap"
    core = RecorderCore()
    with open(path, "wb") as f:
        w = LogWriter(f, chunk_size=8192)
        for i, (key, payload) in enumerate(items):
            for e in core.ingest(key, payload, T0 + i * MS):
                w.write(e)
        w.writer.add_metadata("fcp.run", {"scenario": sc.name})
        w.finish()
    return path, last


def test_every_channel_of_the_export_decodes_like_foxglove(log_file, tmp_path, capsys):
    src, _ = log_file
    out = tmp_path / "F.mcap"
    assert fcp(["export", str(src), "--foxglove", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    before, after = decode_log(src), decode_log(out)
    assert set(after) == set(before)
    assert all(set(n) == {"decoded"} for n in after.values()), after  # nothing left undecodable
    assert {t: sum(n.values()) for t, n in after.items()} == {t: sum(n.values()) for t, n in before.items()}
    # the recorded fcp/* channels were msgpack, which Foxglove cannot decode
    assert before[topics.local_path()]["undecodable"] == 2 and before["scene/ego/path"]["decoded"] == 2


def test_export_keeps_the_numbers_metadata_and_channel_metadata(log_file, tmp_path, capsys):
    src, last = log_file
    out = tmp_path / "F.mcap"
    assert fcp(["export", str(src), "--foxglove", str(out)]) == 0
    capsys.readouterr()
    with open(out, "rb") as f:
        reader = make_reader(f)
        msgs = {}
        for schema, channel, m in reader.iter_messages():
            msgs[channel.topic] = (schema, channel, json.loads(m.data) if channel.message_encoding == "json" else m)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert meta == {"fcp.run": {"scenario": "paper_comparative"}}
    schema, channel, path = msgs[topics.local_path()]
    assert schema.name == "fcp.LocalPathMsg" and channel.metadata["fcp.message"] == "LocalPathMsg"
    assert channel.metadata["fcp.source_encoding"] == "msgpack"
    lp = last[topics.local_path()]
    np.testing.assert_array_equal(path["x"], lp.x)  # float64 → JSON → float64 is exact
    assert "stop_s" not in path  # None is left out (Foxglove's parser has no null)
    fo = msgs[topics.frenet_obstacles()][2]
    o = last[topics.frenet_obstacles()].static[0]
    np.testing.assert_array_equal(fo["static"][0]["outline"], np.asarray(o.outline).ravel())
    diag = msgs[topics.diag("ego", "optimizer")][2]
    assert diag["rates_hz"] == [{"key": topics.corridor(), "value": 50.0}]
    raw = msgs[REJECTED_PREFIX + topics.corridor()][2]
    assert raw == {"size": 8, "data": base64.b64encode(b"\x00garbage").decode()}
    assert msgs["scene/ego/tf"][1].message_encoding == "protobuf"  # viewer channels copied as recorded


def test_every_message_type_has_a_foxglove_parsable_schema():
    for model in (ReferencePathMsg, VehicleStateMsg, ObjectListMsg, FrenetObstaclesMsg, PartitionMsg, CorridorMsg,
                  LocalPathMsg, CommandMsg, DiagnosticsMsg):
        assert json_schema_problems(model_schema(model)) == [], model.__name__


def test_export_of_a_file_that_is_not_mcap_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not mcap at all")
    assert fcp(["export", str(bad), "--foxglove", str(tmp_path / "F.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err and not (tmp_path / "F.mcap").exists()
