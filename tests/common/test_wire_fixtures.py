"""Fixtures from the past: the msgpack bytes of every message type and a small MCAP log, as each wire format's code
wrote them (tests/fixtures/wire/v<N>/, written once by tests/fixtures/wire/write_fixtures.py), read two ways.

- With msgpack and the mcap library only (no project code on the reading side), against the layout written out
  below by hand (`SPECS`): what a foreign reader (a notebook, a Foxglove extension, another language) relies on.
- With the project's readers (`common.codec.decode`, `services.recorder.log.read_log`, `fcp inspect`): today's
  code must read every version's bytes, and write each field they hold back unchanged.

So an added optional field (a default) passes: old bytes still decode, and the field is new on the way back. A
field removed, renamed or retyped, or a new required one, fails here: such a change bumps
`common.codec.WIRE_VERSION`, writes the fixtures of the new version (the old ones stay) and keeps reading the old.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import struct
from pathlib import Path
from typing import Any

import msgpack
import pytest
from mcap.reader import make_reader

from common.codec import WIRE_VERSION, decode, encode
from common.messages import CHANNEL_MESSAGES, AdminEventMsg, DiagnosticsMsg, message_for_key

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "wire"
RUN = "20260101T000000Z-fixture"
T0 = 1_767_225_600_000_000_000  # the first frame [ns]

# -- the wire layout of each version, by hand: a map of field → kind -----------------------------------------------
# kinds: int, float, str, bool; f8 / f8x2 / f8x3: bytes of little-endian float64 values, rows of 1, 2 or 3; u4:
# bytes of little-endian uint32; "?kind": that or nil; [kind]: a list; {"*": kind}: a map of strings to kind; a
# dict of fields: a nested map
HEADER = {"stamp_ns": "int", "seq": "int", "source": "str", "cycle": "int", "run": "str", "frame_ns": "int"}
FRENET_OBSTACLE = {
    "id": "str", "kind": "str", "members": ["str"], "s": "float", "d": "float", "heading": "float", "speed": "float",
    "vs": "float", "vd": "float", "outline": "f8x2", "points": "f8x2", "footprint": "f8x2", "dynamic": "bool",
    "predicted_knots": "?u4", "predicted_d": "?f8", "prediction": "?f8x3"}
V1 = {
    "ReferencePathMsg": {"header": HEADER, "scenario": "str", "waypoints": "f8x2", "right_limit": "float",
                         "left_limit": "float", "lane_width": "float", "goal_s": "float", "cruise_speed": "float",
                         "profile": "?f8x2", "profile_s": "?f8"},
    "VehicleStateMsg": {"header": HEADER, "x": "float", "y": "float", "yaw": "float", "speed": "float",
                        "steer": "float", "accel": "float", "stamp": "float",
                        "vehicle": {"length": "float", "width": "float", "lf": "float", "lr": "float",
                                    "max_steer": "float", "max_speed": "float", "max_accel": "float",
                                    "max_decel": "float"}},
    "ObjectListMsg": {"header": HEADER,
                      "ego": {"x": "float", "y": "float", "yaw": "float", "speed": "float", "steer": "float",
                              "accel": "float", "stamp": "float"},
                      "objects": [{"id": "str", "kind": "str", "x": "float", "y": "float", "yaw": "float",
                                   "speed": "float", "length": "float", "width": "float"}]},
    "FrenetObstaclesMsg": {"header": HEADER,
                           "ego": {"s": "float", "d": "float", "phi": "float", "speed": "float", "x": "float",
                                   "y": "float", "yaw": "float"},
                           "grid": {"s0": "float", "ds": "float", "n": "int"},
                           "road": {"right": "float", "left": "float", "profile": "?f8x2", "profile_s": "?f8"},
                           "static": [FRENET_OBSTACLE], "dynamic": [FRENET_OBSTACLE]},
    "PartitionMsg": {"header": HEADER, "lower": ["str"], "upper": ["str"], "risk": ["str"], "blocked": ["str"],
                     "policy": "str", "governor": "str", "epoch": "int"},
    "CorridorMsg": {"header": HEADER, "s": "f8", "d_lb": "f8", "d_ub": "f8", "blocked": ["bool"], "governor": "str",
                    "epoch": "int", "partition_cycle": "?int"},
    "LocalPathMsg": {"header": HEADER, "status": "str", "s": "f8", "d": "f8", "phi": "f8", "u": "f8", "x": "f8",
                     "y": "f8", "yaw": "f8", "kappa": "f8", "cost": "?float", "iterations": "int", "solve_ms": "float",
                     "max_slack": "float", "solver": "str", "message": "str", "stop_s": "?float", "governor": "str",
                     "epoch": "int"},
    "CommandMsg": {"header": HEADER, "speed": "float", "accel": "float", "steer": "float", "stop": "bool",
                   "reason": "str", "path_cycle": "?int"},
    "DiagnosticsMsg": {"header": HEADER, "service": "str", "instance": "str", "pid": "int", "state": "str",
                       "published": "int", "received": "int", "rejected": "int", "dropped": "int", "errors": "int",
                       "rejected_by_key": {"*": "int"}, "dropped_by_key": {"*": "int"}, "rates_hz": {"*": "float"},
                       "latency_ms": {"*": "float"}, "notes": ["str"]},
    "AdminEventMsg": {"header": HEADER, "service": "str", "instance": "str", "event": "str", "detail": {"*": "str"}},
}
SPECS = {1: V1}  # wire format → its layout; a new version adds its own
ROW_BYTES = {"f8": 8, "f8x2": 16, "f8x3": 24, "u4": 4}


def versions() -> list[int]:
    return sorted(int(p.name[1:]) for p in FIXTURES.glob("v*") if p.is_dir() and re.fullmatch(r"v\d+", p.name))


def fixtures() -> list[tuple[int, str]]:
    return [(v, name) for v in versions() for name in sorted(SPECS.get(v, V1))]


def conforms(value: Any, kind: Any, where: str, exact: bool) -> list[str]:
    """Where `value` (as msgpack decoded it) differs from `kind`; `exact`: no fields beyond the layout's."""
    if isinstance(kind, str) and kind.startswith("?"):
        return [] if value is None else conforms(value, kind[1:], where, exact)
    if isinstance(kind, list):
        if not isinstance(value, list):
            return [f"{where}: a list expected, got {type(value).__name__}"]
        return [e for i, v in enumerate(value) for e in conforms(v, kind[0], f"{where}[{i}]", exact)]
    if isinstance(kind, dict) and set(kind) == {"*"}:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            return [f"{where}: a map of strings expected"]
        return [e for k, v in value.items() for e in conforms(v, kind["*"], f"{where}.{k}", exact)]
    if isinstance(kind, dict):
        if not isinstance(value, dict):
            return [f"{where}: a map expected, got {type(value).__name__}"]
        out = [f"{where}.{k}: missing" for k in kind if k not in value]
        out += [f"{where}.{k}: not in the layout" for k in value if exact and k not in kind]
        return out + [e for k in kind if k in value for e in conforms(value[k], kind[k], f"{where}.{k}", exact)]
    if kind in ROW_BYTES:
        if not isinstance(value, bytes) or len(value) % ROW_BYTES[kind]:
            return [f"{where}: bytes of whole {kind} rows expected, got {type(value).__name__}"]
        if kind.startswith("f8") and not all(map(math.isfinite, struct.unpack(f"<{len(value) // 8}d", value))):
            return [f"{where}: a non-finite float"]
        return []
    python = {"int": int, "float": float, "str": str, "bool": bool}[kind]
    return [] if type(value) is python else [f"{where}: {kind} expected, got {type(value).__name__}"]


def kept(old: Any, new: Any, where: str = "") -> list[str]:
    """Where `new` (today's re-encoding) does not hold `old`'s fields unchanged; fields only in `new` are fine."""
    if isinstance(old, dict):
        if not isinstance(new, dict):
            return [f"{where}: no longer a map"]
        return [e for k, v in old.items()
                for e in ([f"{where}.{k}: gone"] if k not in new else kept(v, new[k], f"{where}.{k}"))]
    if isinstance(old, list):
        if not isinstance(new, list) or len(new) != len(old):
            return [f"{where}: a different list"]
        return [e for i, (a, b) in enumerate(zip(old, new)) for e in kept(a, b, f"{where}[{i}]")]
    return [] if type(old) is type(new) and old == new else [f"{where}: {old!r} became {new!r}"]


# -- the files -----------------------------------------------------------------------------------------------------
def test_every_wire_format_has_its_layout_and_the_current_one_every_message_type():
    assert versions() == list(range(1, WIRE_VERSION + 1)), "tests/fixtures/wire/ needs v1 .. v<WIRE_VERSION>"
    assert set(SPECS) == set(versions())
    types = {m.__name__ for m in CHANNEL_MESSAGES.values()} | {DiagnosticsMsg.__name__, AdminEventMsg.__name__}
    current = FIXTURES / f"v{WIRE_VERSION}"
    assert {p.stem for p in current.glob("*.msgpack")} == types == set(SPECS[WIRE_VERSION])
    assert (current / "log.mcap").is_file()


@pytest.mark.parametrize(("version", "name"), fixtures())
def test_the_bytes_have_the_documented_layout_read_with_msgpack_alone(version, name):
    raw = (FIXTURES / f"v{version}" / f"{name}.msgpack").read_bytes()
    value = msgpack.unpackb(raw, raw=False)
    assert conforms(value, SPECS[version][name], name, exact=True) == []
    h = value["header"]
    assert h["cycle"] == 1 and h["seq"] == 1 and h["run"] == RUN and h["stamp_ns"] >= T0 + 100_000_000


def test_the_route_and_the_vehicle_are_the_scenarios_read_with_msgpack_alone():
    scenario = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    route = msgpack.unpackb((FIXTURES / "v1" / "ReferencePathMsg.msgpack").read_bytes(), raw=False)
    points = route["waypoints"]
    assert struct.unpack(f"<{len(points) // 8}d", points) == tuple(
        float(c) for p in scenario["reference_path"]["waypoints"] for c in p)  # row-major [x, y] rows
    state = msgpack.unpackb((FIXTURES / "v1" / "VehicleStateMsg.msgpack").read_bytes(), raw=False)
    for field, value in scenario["ego"]["vehicle"].items():
        assert state["vehicle"][field] == value, field
    path = msgpack.unpackb((FIXTURES / "v1" / "LocalPathMsg.msgpack").read_bytes(), raw=False)
    n = len(path["s"]) // 8
    assert n > 2 and all(len(path[k]) == 8 * n for k in ("d", "phi", "x", "y", "yaw", "kappa"))
    assert len(path["u"]) == 8 * (n - 1)  # a steering input per segment


@pytest.mark.parametrize(("version", "name"), fixtures())
def test_todays_reader_decodes_the_bytes_and_writes_every_field_back_unchanged(version, name):
    raw = (FIXTURES / f"v{version}" / f"{name}.msgpack").read_bytes()
    model = {m.__name__: m for m in (*CHANNEL_MESSAGES.values(), DiagnosticsMsg, AdminEventMsg)}[name]
    msg = decode(raw, model)
    again = msgpack.unpackb(encode(msg), raw=False)
    assert kept(msgpack.unpackb(raw, raw=False), again, name) == []
    # today's bytes still have the layout of this version, maybe with optional fields added
    assert conforms(again, SPECS[version][name], name, exact=False) == []


# -- the log -------------------------------------------------------------------------------------------------------
def _counts() -> dict[str, int]:
    """Messages per fcp topic the fixture log holds: three cycles, the route once."""
    keys = {"route/reference": 1, "vehicle/state": 3, "perception/objects": 3, "frenet/obstacles": 3,
            "decision/partition": 3, "corridor": 3, "path/local": 3, "control/command": 3, "diag/optimizer": 3,
            "diag/decision/events": 3}
    return {f"fcp/ego/{k}": n for k, n in keys.items()}


@pytest.mark.parametrize("version", versions())
def test_the_log_reads_with_the_mcap_library_alone(version):
    spec = SPECS[version]
    with open(FIXTURES / f"v{version}" / "log.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        assert header.profile == "fcp" and header.library == "fcp-recorder"
        assert [dict(m.metadata) for m in reader.iter_metadata() if m.name == "fcp.run"] == [
            {"run_id": RUN, "namespace": "ego"}]
        counts: dict[str, int] = {}
        views: set[str] = set()
        for schema, channel, message in reader.iter_messages():
            if not channel.topic.startswith("fcp/"):
                views.add(schema.name)  # the viewer channels: Foxglove's own schemas
                continue
            name = channel.metadata["fcp.message"]
            assert channel.message_encoding == "msgpack" and channel.metadata["fcp.wire"] == str(version)
            assert schema.name == f"fcp.{name}" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["$schema"].startswith("https://json-schema.org/")
            value = msgpack.unpackb(message.data, raw=False)
            assert conforms(value, spec[name], channel.topic, exact=True) == []
            assert message.publish_time == value["header"]["stamp_ns"] and message.sequence == value["header"]["seq"]
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == _counts()
    assert {"foxglove.SceneUpdate", "foxglove.FrameTransform"} <= views


@pytest.mark.parametrize("version", versions())
def test_the_log_reads_with_the_projects_readers(version):
    from cli.main import main
    from services.recorder.log import read_log, run_metadata
    from services.recorder.summary import recorded_counts, summarize

    path = FIXTURES / f"v{version}" / "log.mcap"
    log = read_log(path)
    assert log.complete and log.warnings() == []  # every CRC holds, every message decodes as its key's type
    assert recorded_counts(log).by_key == _counts()
    for m in log.messages:
        if message_for_key(m.topic) is not None:
            assert kept(msgpack.unpackb(m.data, raw=False),
                        msgpack.unpackb(encode(m.decode(message_for_key(m.topic))), raw=False), m.topic) == []
    s = summarize(log)
    assert (s.primary.frames, s.primary.paths, s.primary.cycles_with_path) == (3, 3, 3)
    assert run_metadata(path) == {"run_id": RUN, "namespace": "ego"}
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert main(["inspect", "--json", str(path)]) == 0
    assert err.getvalue() == "" and json.loads(out.getvalue())["messages"] == len(log.messages)
