"""Recorder core: channels and schemas per key, validation of what is recorded, the Foxglove scene."""

import json
import sys
from pathlib import Path

import jsonschema
import msgpack
import numpy as np
import pytest
from google.protobuf.json_format import MessageToDict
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
    PartitionMsg,
    ReferencePathMsg,
    VehicleStateMsg,
)
from common.model import EgoState
from common.scenario import load_scenario
from composition.pipeline import Planner
from services.recorder.config import RecorderConfig
from services.recorder.core import (
    MESSAGE_ENCODING,
    REJECTED_PREFIX,
    RecorderCore,
    inline_refs,
    message_schema,
    wire_jsonable,
)
from services.recorder.scene import LOWER, UPPER, telemetry_schema, view_channels
from simulation.drive import Drive

sys.path.insert(0, str(Path(__file__).resolve().parent))
from foxglove_rules import json_schema_problems, protobuf_class
from schema_reader import plain, read_payload

SCENARIO = "scenarios/paper_comparative.json"
NS = "ego"


def _header(cycle: int = 3, seq: int = 7, source: str = "x") -> Header:
    return Header(stamp_ns=1_700_000_000_123_456_789, seq=seq, source=source, cycle=cycle)


@pytest.fixture(scope="module")
def cycle_messages():
    """One real planning cycle's messages (route, state, scene, corridor, path, command)."""
    sc = load_scenario(Path(__file__).parents[3] / SCENARIO)
    planner = Planner.for_scenario(sc)
    step = Drive(sc, seed=1).observe()
    assert step.frame is not None
    res = planner.step(step.frame.objects, step.ego)
    h = _header(cycle=step.frame.id)
    ego: EgoState = step.ego
    return {
        topics.reference(NS): ReferencePathMsg.from_scenario(sc, h),
        topics.vehicle_state(NS): VehicleStateMsg.from_ego(ego, sc.ego.vehicle, h),
        topics.frenet_obstacles(NS): FrenetObstaclesMsg.from_scene(res.scene, h, ego),
        topics.corridor(NS): CorridorMsg.from_corridor(res.corridor, h, governor="g", epoch=1),
        topics.local_path(NS): LocalPathMsg.from_result(res.result, h, stop_s=None, governor="g", epoch=1),
        topics.command(NS): CommandMsg(header=h, speed=1.0, accel=0.0, steer=0.0, stop=False, reason="",
                                       path_cycle=step.frame.id),
    }


def test_every_message_schema_is_self_contained_valid_json_schema():
    for model in [*CHANNEL_MESSAGES.values(), DiagnosticsMsg]:
        schema = message_schema(model)
        text = json.dumps(schema)
        assert "$ref" not in text and "$defs" not in text, model.__name__
        jsonschema.Draft202012Validator.check_schema(schema)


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
        for e in entries[1:]:  # viewer messages, decoded as Foxglove decodes them
            decode_view(e)
    assert core.tally.recorded == dict.fromkeys(cycle_messages, 1)


def test_every_array_field_is_decoded_from_its_channel_schema_alone(cycle_messages):
    """Element type, byte order and shape are in the schema: a reader with only the log rebuilds every array
    (of every field that has one in a real cycle, optional ones included) exactly as the codec does."""
    core = RecorderCore(RecorderConfig())
    got = {}
    for key, msg in cycle_messages.items():
        main = core.ingest(key, encode(msg), 42)[0]
        got[key] = read_payload(main.data, json.loads(main.channel.schema.data))
        assert plain(got[key]) == msg.model_dump(mode="json"), key
    route, corridor = got[topics.reference(NS)], got[topics.corridor(NS)]
    assert route["waypoints"].dtype == np.dtype("<f8") and route["waypoints"].shape[1] == 2
    assert corridor["d_lb"].shape == (len(cycle_messages[topics.corridor(NS)].s),)
    obstacles = got[topics.frenet_obstacles(NS)]["static"]
    assert obstacles and all(o["outline"].ndim == 2 for o in obstacles)
    knots = [o["predicted_knots"] for o in got[topics.frenet_obstacles(NS)]["dynamic"] if o["predicted_knots"] is not None]
    assert all(k.dtype == np.dtype("<u4") for k in knots)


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


def decode_view(e) -> dict:
    """A viewer entry decoded as Foxglove does: protobuf from the schema's FileDescriptorSet, json
    against a schema that passes Foxglove's parser rules. Returns the message as a dict."""
    sch = e.channel.schema
    if e.channel.message_encoding == "protobuf":
        assert sch.encoding == "protobuf"
        m = protobuf_class(sch.name, sch.data)()
        m.ParseFromString(e.data)
        return MessageToDict(m, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
    assert e.channel.message_encoding == "json" and sch.encoding == "jsonschema"
    doc = json.loads(sch.data)
    assert json_schema_problems(doc) == []
    value = json.loads(e.data)
    jsonschema.validate(value, doc)
    return value


def _views(core: RecorderCore, messages) -> dict[str, dict]:
    """The newest decoded viewer message per topic after ingesting `messages` (key → msg)."""
    out = {}
    advertised = {m.topic: m.schema_name for m in view_channels(NS)}
    for key, msg in messages.items():
        for e in core.ingest(key, encode(msg), 1_000)[1:]:
            assert advertised[e.channel.topic] == e.channel.schema.name
            out[e.channel.topic] = decode_view(e)
    return out


def test_scene_shows_route_ego_obstacles_corridor_path_in_map_frame(cycle_messages):
    scene = _views(RecorderCore(), cycle_messages)
    assert set(scene) == {f"scene/{NS}/{w}" for w in ("route", "tf", "ego", "obstacles", "corridor", "path",
                                                        "path_poses", "telemetry")}
    # a live view advertises these up front: every topic written is among them, with the same schema
    advertised = {m.topic: m.schema_name for m in view_channels(NS)}
    assert set(advertised) == set(scene) | {f"scene/{NS}/trajectory"}
    updates = {t: u for t, u in scene.items() if t.rsplit("/", 1)[1] not in ("tf", "path_poses", "telemetry")}
    for topic, upd in updates.items():  # complete on its own: a seek to it shows everything of its topic
        assert upd["deletions"][0]["type"] == "ALL", topic
    ents = [ent for upd in updates.values() for ent in upd["entities"]]
    assert {ent["frame_id"] for ent in ents} == {"map", "ego"}
    path = scene[f"scene/{NS}/path"]["entities"][0]["lines"][0]["points"]
    lp = cycle_messages[topics.local_path(NS)]
    np.testing.assert_allclose([[p["x"], p["y"]] for p in path], np.c_[lp.x, lp.y])
    poses = scene[f"scene/{NS}/path_poses"]
    assert poses["frame_id"] == "map" and len(poses["poses"]) == len(lp.x)
    q = poses["poses"][-1]["orientation"]
    assert 2 * np.arctan2(q["z"], q["w"]) == pytest.approx(lp.yaw[-1])
    cor = scene[f"scene/{NS}/corridor"]["entities"][0]["lines"]
    assert len(cor) == 2 and len(cor[0]["points"]) == len(cycle_messages[topics.corridor(NS)].s)
    fo = cycle_messages[topics.frenet_obstacles(NS)]
    ids = {ent["id"] for ent in scene[f"scene/{NS}/obstacles"]["entities"]}
    assert {f"obstacle/{o.id}" for o in fo.static + fo.dynamic} <= ids
    [ego] = scene[f"scene/{NS}/ego"]["entities"]
    assert ego["frame_id"] == "ego" and ego["frame_locked"]
    assert ego["cubes"][0]["size"]["x"] == pytest.approx(4.5) and ego["lines"][0]["type"] == "LINE_LOOP"
    tf = scene[f"scene/{NS}/tf"]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("map", "ego")
    assert tf["translation"]["x"] == pytest.approx(fo.ego.x) and tf["translation"]["y"] == pytest.approx(fo.ego.y)
    tel = scene[f"scene/{NS}/telemetry"]
    assert tel["cycle"] == lp.header.cycle and tel["status"] == lp.status and tel["iterations"] == lp.iterations
    assert tel["speed"] == cycle_messages[topics.vehicle_state(NS)].speed


def test_obstacles_are_coloured_by_the_governors_side(cycle_messages):
    fo = cycle_messages[topics.frenet_obstacles(NS)]
    ids = [o.id for o in fo.static]
    assert len(ids) >= 2, "the scenario's first cycle sees two static obstacles"
    part = PartitionMsg(header=_header(), lower=[ids[0]], upper=[ids[1]], risk=[], blocked=[], policy="cost",
                        governor="g", epoch=3)
    msgs = {topics.reference(NS): cycle_messages[topics.reference(NS)], topics.partition(NS): part,
            topics.frenet_obstacles(NS): fo, topics.local_path(NS): cycle_messages[topics.local_path(NS)]}
    views = _views(RecorderCore(), msgs)
    ents = {e["id"]: e for e in views[f"scene/{NS}/obstacles"]["entities"]}
    lower, upper = ents[f"obstacle/{ids[0]}"], ents[f"obstacle/{ids[1]}"]
    assert {m["key"]: m["value"] for m in lower["metadata"]}["side"] == "lower"
    assert lower["lines"][0]["color"]["r"] == pytest.approx(LOWER[0])
    assert upper["lines"][0]["color"]["b"] == pytest.approx(UPPER[2]) and upper["lines"][0]["color"]["r"] < 0.5
    tel = views[f"scene/{NS}/telemetry"]
    assert {(s["id"], s["side"]) for s in tel["sides"]} == {(ids[0], "lower"), (ids[1], "upper")}
    assert tel["governor"] == "g" and tel["policy"] == "cost"


def test_corridor_names_its_governor_epoch_and_the_policy_of_its_partition(cycle_messages):
    """During a hand-over two governors partition the same cycle; a corridor names the one bounds followed, and
    the policy of that partition (of an older cycle when bounds held a silent governor's last partition)."""
    corridor = cycle_messages[topics.corridor(NS)]
    core = RecorderCore()
    core.ingest(topics.reference(NS), encode(cycle_messages[topics.reference(NS)]), 1)

    def partition(cycle: int, governor: str, epoch: int, policy: str) -> None:
        msg = PartitionMsg(header=_header(cycle=cycle), lower=[], upper=[], risk=[], blocked=[], policy=policy,
                           governor=governor, epoch=epoch)
        core.ingest(topics.partition(NS), encode(msg), 1)

    def shown(cycle: int, **update) -> dict[str, str]:
        msg = corridor.model_copy(update={"header": _header(cycle=cycle), **update})
        [e] = [e for e in core.ingest(topics.corridor(NS), encode(msg), 1)[1:] if e.channel.topic.endswith("corridor")]
        return {m["key"]: m["value"] for m in decode_view(e)["entities"][0]["metadata"]}

    partition(10, "old", 1, "cost")
    partition(10, "new", 2, "risk")
    assert shown(10, governor="old", epoch=1) | {"cycle": "-"} == {
        "cycle": "-", "blocked_knots": "0", "governor": "old", "epoch": "1", "policy": "cost"}
    assert shown(10, governor="new", epoch=2)["policy"] == "risk"
    partition(11, "new", 2, "hysteresis")
    assert shown(12, governor="new", epoch=2, partition_cycle=11)["policy"] == "hysteresis"  # held from cycle 11
    closed = shown(13, governor="", epoch=0, blocked=[True] * len(corridor.s))
    assert (closed["governor"], closed["policy"]) == ("none", "unknown")


def test_telemetry_gives_stage_latencies_from_the_cycles_stamps(cycle_messages):
    core = RecorderCore()
    t0 = 1_700_000_000_000_000_000
    chain = [(topics.frenet_obstacles(NS), 2), (topics.partition(NS), 5), (topics.corridor(NS), 6),
             (topics.local_path(NS), 21)]
    part = PartitionMsg(header=_header(), lower=[], upper=[], risk=[], blocked=[], policy="cost", governor="g",
                        epoch=1)
    msgs = {**cycle_messages, topics.partition(NS): part}
    tel = None
    for key, ms in chain:
        msg = msgs[key].model_copy(update={"header": Header(stamp_ns=t0 + ms * 1_000_000, seq=1, source="x",
                                                            cycle=9)})
        for e in core.ingest(key, encode(msg), 5)[1:]:
            if e.channel.topic.endswith("/telemetry"):
                tel = decode_view(e)
    assert tel is not None and tel["cycle"] == 9
    lat = tel["latency_ms"]
    assert lat["decision"] == pytest.approx(3.0) and lat["bounds"] == pytest.approx(1.0)
    assert lat["optimizer"] == pytest.approx(15.0) and "perception" not in lat  # no ObjectList of cycle 9


def test_telemetry_schema_follows_foxglove_rules_and_the_checker_catches_violations():
    assert json_schema_problems(telemetry_schema()) == []
    bad = {"type": "object", "properties": {
        "a": {"type": "array", "maxItems": 0}, "b": {"anyOf": [{"type": "number"}, {"type": "null"}]},
        "c": {"oneOf": [{"const": "x"}]}, "d": {"type": "string", "contentEncoding": "base16"},
        "e": {"type": "object", "additionalProperties": {"type": "number"}}}}
    assert [p.split(":")[0] for p in json_schema_problems(bad)] == ["root.a", "root.b", "root.c", "root.d", "root.e"]
    assert json_schema_problems({"type": "array", "items": {"type": "number"}}) == ["root: not {'type': 'object'}"]


def test_trajectory_is_resent_whole_and_thinned(cycle_messages):
    core = RecorderCore(RecorderConfig(trajectory_segment=4, trajectory_spacing=1.0))
    state = cycle_messages[topics.vehicle_state(NS)]
    updates = []
    for i in range(12):
        msg = state.model_copy(update={"x": 0.5 * i, "y": 0.0, "header": _header(seq=i)})
        for e in core.ingest(topics.vehicle_state(NS), encode(msg), i):
            if e.channel.topic.endswith("/trajectory"):
                updates.append(decode_view(e))
    assert len(updates) == 3  # every 4 states
    xs = [[p.get("x", 0.0) for p in u["entities"][0]["lines"][0]["points"]] for u in updates]
    # points ≥ 1 m apart, the newest position last; each update holds the whole drive so far
    assert xs == [[0.0, 1.0, 1.5], [0.0, 1.0, 2.0, 3.0, 3.5], [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 5.5]]
    assert all(u["deletions"][0]["type"] == "ALL" and u["entities"][0]["id"] == "trajectory" for u in updates)


@settings(max_examples=30, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text() | st.binary(),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c, max_size=3),
                    max_leaves=10))
def test_wire_jsonable_is_json_serialisable_and_keeps_non_binary_values(value):
    out = wire_jsonable(value)
    json.dumps(out)
    if not isinstance(value, bytes | list | dict):
        assert out == value


def test_tally_answers_and_summarises_what_was_recorded():
    from services.recorder.core import Tally

    t = Tally()
    t.count(t.recorded, "fcp/ego/a")
    t.count(t.recorded, "fcp/ego/a")
    t.count(t.rejected, "fcp/ego/b")
    t.scene = 3
    assert t.answer("L.mcap", finished=True) == {"file": "L.mcap", "recorded": {"fcp/ego/a": 2},
                                                "rejected": {"fcp/ego/b": 1}, "scene": 3, "finished": True}
    assert t.summary("L.mcap") == "recorded 2 messages on 1 keys (1 rejected, 3 viewer messages) to L.mcap"
    assert t.summary(None).endswith("live only, no file")
