"""Recorder core: channels and schemas per key, validation of what is recorded, the Foxglove scene."""

import json
from pathlib import Path

import jsonschema
import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import topics
from common.codec import encode
from common.messages import (
    CHANNEL_MESSAGES,
    CommandMsg,
    CorridorMsg,
    DiagnosticsMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import EgoState
from common.scenario import load_scenario
from services.pipeline import Planner
from services.recorder.config import RecorderConfig
from services.vehicle_bridge.runner import ScenarioRun
from services.recorder.core import (
    MESSAGE_ENCODING,
    REJECTED_PREFIX,
    SCENE_SCHEMA_NAME,
    RecorderCore,
    inline_refs,
    message_schema,
    scene_update_schema,
    wire_jsonable,
)

SCENARIO = "scenarios/paper_comparative.json"
NS = "ego"


def _header(cycle: int = 3, seq: int = 7, source: str = "x") -> Header:
    return Header(stamp_ns=1_700_000_000_123_456_789, seq=seq, source=source, cycle=cycle)


@pytest.fixture(scope="module")
def cycle_messages():
    """One real planning cycle's messages (route, state, scene, corridor, path, command)."""
    sc = load_scenario(Path(__file__).parents[3] / SCENARIO)
    planner = Planner.for_scenario(sc)
    run = ScenarioRun(sc, seed=1)
    run.start()
    tick = run.tick()
    while tick.perception is None:
        tick = run.tick()
    p = tick.perception
    res = planner.step(p.objects, p.ego)
    h = _header(cycle=p.frame)
    ego: EgoState = p.ego
    return {
        topics.reference(NS): ReferencePathMsg.from_scenario(sc, h),
        topics.vehicle_state(NS): VehicleStateMsg.from_ego(ego, sc.ego.vehicle, h),
        topics.frenet_obstacles(NS): FrenetObstaclesMsg.from_scene(res.scene, h, ego),
        topics.corridor(NS): CorridorMsg.from_corridor(res.corridor, h, governor="g", epoch=1),
        topics.local_path(NS): LocalPathMsg.from_result(res.result, h, stop_s=None, governor="g", epoch=1),
        topics.command(NS): CommandMsg(header=h, speed=1.0, accel=0.0, steer=0.0, stop=False, reason="",
                                       path_cycle=p.frame),
    }


def test_every_message_schema_is_self_contained_valid_json_schema():
    for model in [*CHANNEL_MESSAGES.values(), DiagnosticsMsg]:
        schema = message_schema(model)
        text = json.dumps(schema)
        assert "$ref" not in text and "$defs" not in text, model.__name__
        jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator.check_schema(scene_update_schema())


def test_inline_refs_resolves_nested_and_rejects_recursion():
    s = {"$defs": {"A": {"type": "object", "properties": {"b": {"$ref": "#/$defs/B"}}}, "B": {"type": "integer"}},
         "properties": {"a": {"$ref": "#/$defs/A", "description": "kept"}}}
    assert inline_refs(s) == {"properties": {"a": {"type": "object", "properties": {"b": {"type": "integer"}},
                                                   "description": "kept"}}}
    with pytest.raises(ValueError, match="recursive"):
        inline_refs({"$defs": {"A": {"items": {"$ref": "#/$defs/A"}}}, "$ref": "#/$defs/A"})


def test_recorded_messages_validate_against_their_channel_schema(cycle_messages):
    core = RecorderCore(RecorderConfig())
    for key, msg in cycle_messages.items():
        entries = core.ingest(key, encode(msg), 42)
        main = entries[0]
        assert main.channel.topic == key and main.channel.message_encoding == MESSAGE_ENCODING
        assert main.publish_time == msg.header.stamp_ns and main.log_time == 42 and main.sequence == 7
        schema = json.loads(main.channel.schema.data)
        jsonschema.validate(wire_jsonable(msgpack.unpackb(main.data, raw=False)), schema)
        for e in entries[1:]:  # scene updates
            assert e.channel.schema.name == SCENE_SCHEMA_NAME and e.channel.message_encoding == "json"
            jsonschema.validate(json.loads(e.data), json.loads(e.channel.schema.data))
    assert core.tally.recorded == dict.fromkeys(cycle_messages, 1)


def test_schema_rejects_a_message_of_another_type(cycle_messages):
    schema = message_schema(LocalPathMsg)
    corridor = wire_jsonable(msgpack.unpackb(encode(cycle_messages[topics.corridor(NS)]), raw=False))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(corridor, schema)


def test_invalid_payload_goes_to_rejected_channel_unknown_key_to_schemaless():
    core = RecorderCore()
    [e] = core.ingest(topics.corridor(NS), b"\x00garbage", 5)
    assert e.channel.topic == REJECTED_PREFIX + topics.corridor(NS) and e.channel.schema is None
    assert e.data == b"\x00garbage"
    assert core.tally.rejected == {topics.corridor(NS): 1} and core.tally.recorded == {}
    [u] = core.ingest("fcp/ego/something/else", b"abc", 6)
    assert u.channel.topic == "fcp/ego/something/else" and u.channel.schema is None
    # channel specs are built once per key
    assert core.ingest(topics.corridor(NS), b"", 7)[0].channel is e.channel


def test_scene_shows_route_ego_obstacles_corridor_path_in_map_frame(cycle_messages):
    core = RecorderCore()
    scene = {}
    for key, msg in cycle_messages.items():
        for e in core.ingest(key, encode(msg), 1_000):
            if e.channel.schema and e.channel.schema.name == SCENE_SCHEMA_NAME:
                scene[e.channel.topic] = json.loads(e.data)
    assert set(scene) == {f"scene/{NS}/{w}" for w in ("route", "ego", "obstacles", "corridor", "path")}
    ents = [ent for upd in scene.values() for ent in upd["entities"]]
    assert all(ent["frame_id"] == "map" for ent in ents)
    path = scene[f"scene/{NS}/path"]["entities"][0]["lines"][0]["points"]
    lp = cycle_messages[topics.local_path(NS)]
    np.testing.assert_allclose([[p["x"], p["y"]] for p in path], np.c_[lp.x, lp.y])
    cor = scene[f"scene/{NS}/corridor"]["entities"][0]["lines"]
    assert len(cor) == 2 and len(cor[0]["points"]) == len(cycle_messages[topics.corridor(NS)].s)
    fo = cycle_messages[topics.frenet_obstacles(NS)]
    ids = {ent["id"] for ent in scene[f"scene/{NS}/obstacles"]["entities"]}
    assert {f"obstacle/{o.id}" for o in fo.static + fo.dynamic} <= ids
    assert scene[f"scene/{NS}/obstacles"]["deletions"][0]["type"] == 1  # vanished obstacles disappear
    ego = scene[f"scene/{NS}/ego"]["entities"][0]["cubes"][0]
    assert ego["size"]["x"] == pytest.approx(4.5) and ego["pose"]["position"]["x"] == pytest.approx(fo.ego.x)


def test_trajectory_is_written_as_persistent_contiguous_segments(cycle_messages):
    core = RecorderCore(RecorderConfig(trajectory_segment=4))
    state = cycle_messages[topics.vehicle_state(NS)]
    segments = []
    for i in range(10):
        msg = state.model_copy(update={"x": float(i), "header": _header(seq=i)})
        for e in core.ingest(topics.vehicle_state(NS), encode(msg), i):
            if e.channel.topic.endswith("/trajectory"):
                segments.append(json.loads(e.data)["entities"][0])
    assert [s["id"] for s in segments] == ["trajectory/0", "trajectory/1", "trajectory/2"]
    xs = [[p["x"] for p in s["lines"][0]["points"]] for s in segments]
    assert xs == [[0, 1, 2, 3], [3, 4, 5, 6], [6, 7, 8, 9]]  # each starts where the last ended
    assert all(s["lifetime"] == {"sec": 0, "nsec": 0} for s in segments)


@settings(max_examples=30, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text() | st.binary(),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c, max_size=3),
                    max_leaves=10))
def test_wire_jsonable_is_json_serialisable_and_keeps_non_binary_values(value):
    out = wire_jsonable(value)
    json.dumps(out)
    if not isinstance(value, bytes | list | dict):
        assert out == value
